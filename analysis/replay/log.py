"""A granbeam rig log read back for the replay (docs/replay.md): a client of the log's one
reader, ``granbeam.shaker_bridge.rig_log.reader``.

``read_log`` gives each channel as one uniform array on its DAQ clock (t = index
* dt; missing blocks as ``Gap`` records and NaN, so a sample's position is its
time), the generator settings, the node statuses (final ones included: the
amplifier's clip count, the exciter's limit count), the level changes, the
scene and the plant parameters the recorder wrote. Samples are not held: each channel
reads the span asked for from the file (docs/replay.md, "Memory"). A file cut short or damaged
part way is read up to and past the damage (intact chunks only): the result is
then marked ``salvaged`` and carries a warning; a file with nothing readable
raises ``LogError``. The walk reads each record once and never waits, so it
cannot hang. Version 1 logs (JSON blocks) read the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from granbeam.shaker_bridge.chain import Setting
from granbeam.shaker_bridge.rig_log.reader import ChannelData, Gap, LogError, read_run, scene_from_dict
from granbeam.shaker_bridge.scene import Scene

__all__ = ["ChannelData", "Gap", "LogError", "RunLog", "read_log", "scene_from_dict"]


@dataclass(frozen=True, eq=False)
class RunLog:
    """A granbeam log read back.

    ``channels`` by name (``gauge/1`` ...); ``scene`` rebuilt from the metadata (None if
    the log has none); ``metadata`` every metadata record (name -> its string map);
    ``settings`` the generator settings from the command channel, in sample order;
    ``gaps`` missing blocks; ``statuses`` the node status messages; ``levels`` the level
    changes (version 2); ``plant`` the recorded plant parameters (strain factors per
    modal metre, gauge and drive positions ...); ``salvaged`` True when the file ended
    early or was damaged and only its intact part was read; ``version`` of the format.
    """

    path: str
    channels: dict[str, ChannelData]
    scene: Scene | None
    metadata: dict[str, dict[str, str]]
    settings: tuple[Setting, ...]
    gaps: tuple[Gap, ...]
    statuses: tuple[dict, ...]
    warnings: tuple[str, ...]
    salvaged: bool
    command_channel: str | None = None
    force_channel: str | None = None
    gauge_channels: tuple[str, ...] = field(default=())
    levels: tuple[dict, ...] = ()
    plant: dict = field(default_factory=dict)
    version: int = 2

    def channel(self, name: str) -> ChannelData:
        try:
            return self.channels[name]
        except KeyError:
            from granbeam.fmu_model.errors import ParameterError

            raise ParameterError("channel", name, ", ".join(sorted(self.channels)) or "(none in the log)") from None

    def final_status(self, node: str) -> dict | None:
        """The last status ``node`` sent (its final counts: clipped, limited, saturated)."""
        found = [s for s in self.statuses if s.get("node") == node]
        return max(found, key=lambda s: s.get("seq", 0)) if found else None


def _settings(channel: ChannelData) -> tuple[Setting, ...]:
    """Generator settings named by the command blocks, one per start sample, in order."""
    found: dict[int, Setting] = {}
    for s in channel.settings:
        try:
            setting = Setting(int(s["start"]), float(s["amplitude"]), float(s["frequency"]),
                              float(s.get("sweep_rate", 0.0)), str(s.get("source", "program")))
        except (KeyError, TypeError, ValueError):
            raise LogError(f"channel {channel.name}: a malformed setting {s!r}") from None
        found.setdefault(setting.start, setting)
    return tuple(found[k] for k in sorted(found))


def _gauge_key(name: str) -> tuple:
    digits = "".join(c for c in name if c.isdigit())
    return (int(digits) if digits else 0, name)


def read_log(path: str | Path, workers: int | None = 1) -> RunLog:
    """Read a granbeam MCAP log (see the module docstring): its channels stay in the file and
    are read by span (``ChannelData.span``); ``workers`` processes walk its chunks (None: the
    cores; ``rig_log.reader.read_run``)."""
    run = read_run(path, workers=workers)
    channels = run.channels
    command = next((n for n, c in channels.items() if c.settings), None)
    if command is None:
        command = next((n for n in channels if "command" in n or "generator" in n), None)
    force = next((n for n in channels if "force" in n), None)
    gauges = tuple(sorted((n for n in channels if n.startswith("gauge") or "/gauge" in n), key=_gauge_key))
    settings = _settings(channels[command]) if command is not None else ()
    return RunLog(path=str(path), channels=channels, scene=run.scene, metadata=run.metadata, settings=settings,
                  gaps=run.gaps, statuses=run.statuses, warnings=run.warnings, salvaged=run.damaged,
                  command_channel=command, force_channel=force, gauge_channels=gauges, levels=run.levels,
                  plant=run.plant, version=run.version)
