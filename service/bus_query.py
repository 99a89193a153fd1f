"""Answering Zenoh queries: JSON replies and errors, selector parameters, and late answers
(`KEEP_QUERY`, `finish_query`) for handlers that reply outside the worker."""

from __future__ import annotations

import json
import logging
from typing import Any

import zenoh

log = logging.getLogger(__name__)

KEEP_QUERY = object()
"""A queryable handler returns this to answer later (it must then call `finish_query(query)`)."""


def finish_query(query: zenoh.Query) -> None:
    """Send the final reply of a query answered outside its handler."""
    try:
        query.drop()
    except zenoh.ZError as e:  # the query is already finished
        log.debug("query drop: %s", e)


def reply_json(query: zenoh.Query, obj: Any) -> None:
    query.reply(query.key_expr, json.dumps(obj, allow_nan=False).encode())


def reply_error(query: zenoh.Query, reason: str) -> None:
    query.reply_err(json.dumps({"error": reason}).encode())


def query_params(query: zenoh.Query) -> dict[str, str]:
    """Selector parameters as a dict. Zenoh separates them with ';'; '&' (URL habit: `?from=1&to=2`) is
    accepted too."""
    out: dict[str, str] = {}
    for k, v in dict(query.parameters).items():
        parts = f"{k}={v}".split("&")
        for part in parts:
            key, _, val = part.partition("=")
            if key:
                out[key] = val
    return out
