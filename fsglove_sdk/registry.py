"""Plugin discovery through ``importlib.metadata`` entry points.

A plugin that fails to import, is not the right kind of class, or declares an
incompatible API version is reported with its error and skipped; it never
stops the others from loading.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata

from fsglove_sdk.plugin_api import (
    API_VERSION,
    GROUP_EXPORTERS,
    GROUP_RETARGETERS,
    GROUP_ROBOT_OUTPUTS,
    GROUP_SOURCES,
    GROUP_TRACKERS,
    GROUPS,
    Exporter,
    Plugin,
    Retargeter,
    RobotOutput,
    Source,
    Tracker,
)

_BASE_FOR_GROUP: dict[str, type[Plugin]] = {
    GROUP_SOURCES: Source,
    GROUP_TRACKERS: Tracker,
    GROUP_EXPORTERS: Exporter,
    GROUP_RETARGETERS: Retargeter,
    GROUP_ROBOT_OUTPUTS: RobotOutput,
}


class PluginError(RuntimeError):
    """A plugin that was asked for by name could not be used."""


@dataclass(frozen=True)
class PluginInfo:
    """What discovery found for one entry point.

    ``obj`` is the loaded class, or ``None`` when ``error`` says why it is unusable.
    """

    name: str
    group: str
    value: str
    distribution: str
    version: str
    obj: type[Plugin] | None
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.obj is not None


def check_api_version(declared: str, core: str = API_VERSION) -> str:
    """Return "" when a plugin declaring ``declared`` can run on ``core``, else the reason."""
    try:
        d_major, d_minor = (int(p) for p in str(declared).split("."))
        c_major, c_minor = (int(p) for p in core.split("."))
    except ValueError:
        return f"api_version {declared!r} is not '<major>.<minor>'"
    if d_major != c_major:
        return f"api_version {declared} is incompatible with core API {core} (major differs)"
    if d_minor > c_minor:
        return f"api_version {declared} is newer than core API {core}; upgrade fsglove-sdk"
    return ""


def _load(ep: metadata.EntryPoint, group: str) -> PluginInfo:
    dist = ep.dist.name if ep.dist is not None else "?"
    version = ep.dist.version if ep.dist is not None else "?"
    base = _BASE_FOR_GROUP[group]
    try:
        obj = ep.load()
    except Exception as exc:  # a broken plugin must never stop discovery
        return PluginInfo(ep.name, group, ep.value, dist, version, None, f"{type(exc).__name__}: {exc}")
    if not (isinstance(obj, type) and issubclass(obj, base)):
        return PluginInfo(ep.name, group, ep.value, dist, version, None, f"{ep.value} is not a subclass of {base.__name__}")
    problem = check_api_version(getattr(obj, "api_version", "?"))
    return PluginInfo(ep.name, group, ep.value, dist, version, obj if not problem else None, problem)


def split_spec(spec: str, option: str, example: str) -> tuple[str, str]:
    """Split a ``--source``/``--tracker`` string ``"name:rest"`` into ``(name, rest)`` (``rest`` may be ``""``)."""
    spec = spec.strip()
    if not spec:
        raise ValueError(f"empty {option}; expected e.g. {example}")
    name, _, rest = spec.partition(":")
    return name, rest


def discover(group: str | None = None) -> list[PluginInfo]:
    """Every entry point in ``group`` (or in all fsglove groups), loaded and checked."""
    groups = GROUPS if group is None else (group,)
    for g in groups:
        if g not in _BASE_FOR_GROUP:
            raise ValueError(f"unknown plugin group {g!r}; expected one of {', '.join(GROUPS)}")
    found = []
    for g in groups:
        for ep in sorted(metadata.entry_points(group=g), key=lambda e: e.name):
            found.append(_load(ep, g))
    return found


def load(group: str, name: str) -> type[Plugin]:
    """The plugin class registered as ``name`` in ``group``; ``PluginError`` if unusable.

    Only ``name``'s entry point is imported: the other plugins of the group (and what they
    import, e.g. gRPC's runtime for the network sources) stay out of the process.
    """
    if group not in _BASE_FOR_GROUP:
        raise ValueError(f"unknown plugin group {group!r}; expected one of {', '.join(GROUPS)}")
    eps = metadata.entry_points(group=group)
    infos = [_load(ep, group) for ep in sorted(eps, key=lambda e: e.name) if ep.name == name]
    if not infos:
        available = ", ".join(sorted({ep.name for ep in eps})) or "none"
        raise PluginError(f"no plugin {name!r} in {group} (installed: {available})")
    info = infos[0]
    if info.obj is None:
        raise PluginError(f"plugin {name!r} in {group} ({info.distribution} {info.version}) failed to load: {info.error}")
    return info.obj
