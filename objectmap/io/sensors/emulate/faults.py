"""What an emulator is told to do wrong (the fault plan), what it counts, and its error."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from objectmap.errors import InputError


class EmulatorError(InputError):
    """A log an emulator cannot replay, or a fault specification it cannot parse."""


@dataclass(frozen=True)
class FaultPlan:
    """What to inject, and when. Probabilities are per scan telegram; a scan
    gets at most one of corrupt/drop, and garbage independently of them.
    ``stalls`` and ``reopens`` are ``(before scan index, seconds)`` pairs."""

    garbage: float = 0.0
    corrupt: float = 0.0
    drop: float = 0.0
    stalls: tuple[tuple[int, float], ...] = ()
    reopens: tuple[tuple[int, float], ...] = ()
    seed: int = 0
    garbage_max_bytes: int = 24

    def __post_init__(self) -> None:
        for name in ("garbage", "corrupt", "drop"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise EmulatorError(f"--faults {name}={p}: expected a probability in [0, 1]")
        if self.corrupt + self.drop > 1.0:
            raise EmulatorError("--faults: corrupt + drop must not exceed 1 (one of them per scan)")
        if self.garbage_max_bytes < 1:
            raise EmulatorError("--faults garbage_bytes: expected at least 1")

    @classmethod
    def parse(cls, text: str | None) -> FaultPlan:
        """``garbage=0.05,corrupt=0.02,drop=0.02,stall=2@100,reopen=1.5@200,seed=7``
        (``stall``/``reopen`` may repeat: ``stall=1@50,stall=2@90``)."""
        if not text:
            return cls()
        values: dict[str, Any] = {"stalls": [], "reopens": []}
        for item in text.split(","):
            item = item.strip()
            if not item:
                continue
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep:
                raise EmulatorError(f"--faults {item!r}: expected name=value (garbage, corrupt, drop, stall, reopen, seed)")
            try:
                if key in ("garbage", "corrupt", "drop"):
                    values[key] = float(value)
                elif key == "seed":
                    values["seed"] = int(value)
                elif key == "garbage_bytes":
                    values["garbage_max_bytes"] = int(value)
                elif key in ("stall", "reopen"):
                    seconds, at, index = value.partition("@")
                    if not at:
                        raise ValueError("no @")
                    pair = (int(index), float(seconds))
                    if pair[0] < 0 or pair[1] < 0:
                        raise ValueError("negative")
                    values["stalls" if key == "stall" else "reopens"].append(pair)
                else:
                    raise EmulatorError(
                        f"--faults {item!r}: unknown fault {key!r}; expected garbage, corrupt, drop, stall, reopen, seed"
                    )
            except ValueError:
                shape = "SECONDS@SCAN (e.g. 2@100)" if key in ("stall", "reopen") else "a number"
                raise EmulatorError(f"--faults {item!r}: expected {key}={shape}") from None
        values["stalls"] = tuple(sorted(values["stalls"]))
        values["reopens"] = tuple(sorted(values["reopens"]))
        return cls(**values)


@dataclass
class EmulatorCounts:
    """What was sent and injected (``scans_clean`` = sent without corrupt/drop)."""

    scans_sent: int = 0
    scans_clean: int = 0
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    corrupted: int = 0
    dropped: int = 0
    stalls: int = 0
    reopens: int = 0
    requests: int = 0
    bad_requests: int = 0
    wrong_baud_bytes: int = 0  # host bytes ignored because the host's baud rate differed
    overflow_scans: int = 0  # real-rate scans not sent because the host was not reading
    garbled_scans: int = 0  # scans that went out as noise (host at another baud rate), not in scans_sent
    laps: int = 0
    bytes_sent: int = 0

    def to_dict(self) -> dict[str, int]:
        return asdict(self)
