"""The run directory: one object owns the name of every file a mission writes or reads back.

runs/demo/
  events.jsonl      every record, one JSON object a line (appended, flushed per line)
  checkpoint.json   the state --resume continues from (replaced atomically after each step)
  track.csv         t_s,lat,lon,rel_alt_m about every 2 s of flight (appended)
  maps/map_NNNN.npy each planner map, named by the step it was applied at (0: the first)
  maps/estimate_NNNN.npy  TTA's estimate behind map_NNNN where the planner flies another map
                    (the onboard mode's union flight rule: max(estimate, query's map))
  summary.json, map_start.png, map_end.png, mission.gif, mission.geojson   (written at the end)
  estimate_end.png  TTA's estimate at the end, where the planner's last map is another (at the end)
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

TRACK_HEADER = "t_s,lat,lon,rel_alt_m"
MAP_GLOB = "map_[0-9][0-9][0-9][0-9].npy"


@dataclass(frozen=True)
class RunDir:
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def events(self) -> Path:
        return self.root / "events.jsonl"

    @property
    def checkpoint(self) -> Path:
        return self.root / "checkpoint.json"

    @property
    def track(self) -> Path:
        return self.root / "track.csv"

    @property
    def maps(self) -> Path:
        return self.root / "maps"

    def map_file(self, step: int) -> Path:
        return self.maps / f"map_{step:04d}.npy"

    def estimate_file(self, step: int) -> Path:
        return self.maps / f"estimate_{step:04d}.npy"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    @property
    def estimate_end(self) -> Path:
        return self.root / "estimate_end.png"

    def outputs(self) -> dict[str, Path]:
        """The drawn outputs of a mission that measured at least once."""
        r = self.root
        return {
            "map_start": r / "map_start.png",
            "map_end": r / "map_end.png",
            "gif": r / "mission.gif",
            "geojson": r / "mission.geojson",
        }

    def create(self) -> None:
        self.maps.mkdir(parents=True, exist_ok=True)

    def clear(self) -> None:
        """Remove a previous mission's files (the caller decided that is wanted: --fresh)."""
        drawn = (*self.outputs().values(), self.estimate_end)
        for path in (self.events, self.checkpoint, self.track, self.summary, *drawn):
            path.unlink(missing_ok=True)
        shutil.rmtree(self.maps, ignore_errors=True)

    def start_track(self) -> None:
        """A new track starts with its column names (read_track skips them)."""
        self.root.mkdir(parents=True, exist_ok=True)
        self.track.write_text(TRACK_HEADER + "\n")
