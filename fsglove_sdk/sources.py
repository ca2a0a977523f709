"""Open a glove source from a ``--source`` string.

The text before the first ``:`` names a plugin in the ``fsglove.sources`` group
(built in: ``sim``, ``serial``); the rest goes to that class's ``from_spec``::

    sim                 simulated right glove on virtual serial ports
    sim:left            ... left hand
    serial:glove.toml   the serial driver with that config
    grpc://host:50051   a plugin registered as "grpc"
"""

from __future__ import annotations

from fsglove_sdk.plugin_api import GROUP_SOURCES, Source
from fsglove_sdk.registry import PluginError, load, split_spec


def parse_source_spec(spec: str) -> tuple[str, str]:
    """Split ``"name:rest"`` into ``(name, rest)``; ``rest`` is ``""`` when there is no colon."""
    return split_spec(spec, "--source", "'sim' or 'serial:glove.toml'")


def open_source(spec: str) -> Source:
    """A ready ``Source`` for ``spec``; ``PluginError``/``ValueError`` name what was wrong."""
    name, rest = parse_source_spec(spec)
    cls = load(GROUP_SOURCES, name)
    try:
        return cls.from_spec(rest)
    except NotImplementedError as exc:
        raise PluginError(f"source {name!r}: {exc}") from None
