"""Query parameters of the estimator's `graph` and `estimate` queryables: the known parameter sets,
target-pair lists (`1-2,1-3`), integers, and the `QueryError` a reply names."""

from __future__ import annotations

from visnav.errors import VisnavError

GRAPH_PARAMS = frozenset({"from", "to", "publisher", "seq", "edges_seq", "pose"})
ESTIMATE_PARAMS = frozenset({"key", "relative", "publisher", "seq", "edges_seq", "pose"})


class QueryError(VisnavError, ValueError):
    """A query parameter that does not parse; the reply names it."""


def parse_pairs(text: str | None) -> set[tuple[int, int]] | None:
    """'1-2,1-3' -> {(1, 2), (1, 3)}; None or absent -> None; '' -> empty set."""
    if text is None:
        return None
    out = set()
    for part in text.split(","):
        part = part.strip()
        if part:
            a, _, b = part.partition("-")
            try:
                out.add((min(int(a), int(b)), max(int(a), int(b))))
            except ValueError:
                raise QueryError(f"bad target pair {part!r} (want A-B, e.g. 1-2)") from None
    return out


def int_param(params: dict[str, str], name: str, default: int | None = None) -> int | None:
    if name not in params:
        return default
    try:
        return int(params[name])
    except ValueError:
        raise QueryError(f"{name}={params[name]!r} is not an integer") from None


def check_params(params: dict[str, str], allowed: frozenset[str], what: str) -> None:
    unknown = sorted(set(params) - allowed)
    if unknown:
        hint = " (queries never change the graph; the planner states edge sets)" if {"connected", "failed"} & set(
            unknown) else ""
        raise QueryError(f"{what} query: unknown parameter(s) {', '.join(unknown)}; "
                         f"known: {', '.join(sorted(allowed))}{hint}")


def format_pairs(pairs) -> str:
    return ",".join(f"{a}-{b}" for a, b in sorted((min(p), max(p)) for p in pairs))
