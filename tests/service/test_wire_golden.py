"""The wire format is frozen: payloads written by the single-module codec still decode to the sample
messages and re-encode to the same bytes (golden_payloads.json holds one per message type)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from service_samples import sample_messages

from service import messages as m

GOLDEN = json.loads((Path(__file__).parent / "golden_payloads.json").read_text())


def _name(msg: m.Message) -> str:
    return type(msg).__name__ + (msg.kind if isinstance(msg, m.MeasurementMsg) else "")


SAMPLES = {_name(x): x for x in sample_messages()}


def test_golden_covers_every_sample():
    assert set(GOLDEN) == set(SAMPLES)


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_payload_decodes_and_reencodes_identically(name):
    payload = GOLDEN[name].encode()
    msg = m.decode(payload)
    sample = SAMPLES[name]
    if hasattr(sample, "data"):  # image bytes come from OpenCV's encoder, not from the wire format
        sample = dataclasses.replace(sample, data=msg.data)
    assert msg == sample
    assert m.encode(msg) == payload
