"""JSON in the engine's signatures: the alias of an arbitrary JSON value.

Metadata whose shape is known (a data product's sidecar, the metadata a builder
returns, a result's manifest) is a ``TypedDict`` beside the code that writes it;
:data:`JSONValue` types what really is arbitrary JSON, such as a file just read
(:func:`engine.data.store.read_json`) before the reader states the shape it expects.
"""

from __future__ import annotations

from typing import TypeAlias

__all__ = ["JSONObject", "JSONValue"]

#: any value :func:`json.loads` returns (and :func:`json.dumps` writes)
JSONValue: TypeAlias = str | int | float | bool | list["JSONValue"] | dict[str, "JSONValue"] | None
#: a JSON object
JSONObject: TypeAlias = dict[str, JSONValue]
