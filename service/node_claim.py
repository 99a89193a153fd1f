"""One driver, estimator and planner per robot id: the claim behind `NodeBus.claim`.

Two drivers (or estimators, planners) on one robot id would merge two robots into one graph. The claim
is a liveliness token `visnav/<robot>/alive/<name>/<start_ns>-<publisher id>`: a node that finds another
instance refuses to start (`DuplicateNodeError`); if links come up later and an older instance appears,
the newer one (later start) records `conflict`, stops handling messages and calls `on_conflict`. Other
nodes read the claims through `Bus.instances(name)` and `Bus.claimants(name)` (the driver obeys only the
claimed planner).
"""

from __future__ import annotations

import logging
import time

import zenoh

from service.bus import DuplicateNodeError, NodeBus
from service.messages import ALIVE_PREFIX

log = logging.getLogger(__name__)


def claim_node(node: NodeBus, settle_s: float = 0.3) -> None:
    start_ns = time.time_ns()
    node.instance_id = f"{start_ns}-{node.publisher_id}"
    others = node.bus.instances(node.name, timeout_s=settle_s)
    if others:
        raise DuplicateNodeError(
            f"another {node.name} is already running for robot {node.bus.robot_id} on this bus "
            f"(instance {sorted(others)[0].split('-', 1)[1]}); use another --robot id or stop it")
    prefix = node.bus.key(f"{ALIVE_PREFIX}/{node.name}") + "/"

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        other = str(sample.key_expr)[len(prefix):]
        if other == node.instance_id or node.conflict:
            return
        head = other.split("-", 1)[0]
        other_ns = int(head) if head.isdigit() else 0
        if (other_ns, other) < (start_ns, node.instance_id):
            node.conflict = (f"another {node.name} ({other.split('-', 1)[-1]}) for robot {node.bus.robot_id} "
                             f"was here first: this {node.name} stops")
            log.error("%s", node.conflict)
            node.call_soon(lambda: _stop_for_conflict(node))
        else:
            log.error("a second %s (%s) appeared for robot %s; it should stop", node.name, other.split("-", 1)[-1],
                      node.bus.robot_id)

    node._handles.append(node.bus.session.liveliness().declare_subscriber(prefix + "*", on_token))
    node._handles.append(node.bus.session.liveliness().declare_token(prefix + node.instance_id))


def _stop_for_conflict(node: NodeBus) -> None:
    if node.on_conflict is not None:
        node.on_conflict(node.conflict)
    for h in node._handles:
        try:
            h.undeclare()
        except zenoh.ZError:
            pass
    node._handles.clear()
