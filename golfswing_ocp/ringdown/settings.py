"""Settings of the ring-down fit: table ``[fit]`` of ``problems/identify_ringdown.toml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..params import ProblemFileError, line_of, open_problem

__all__ = ["RingdownSettings", "load_ringdown_settings"]


@dataclass(frozen=True)
class RingdownSettings:
    """Settings of the ring-down fit (table ``[fit]`` of ``problems/identify_ringdown.toml``)."""

    n_modes: int
    resample_rate_hz: float
    start: float | None  # None: automatic
    start_after_peak_s: float
    duration_s: float
    drift: str
    band_hz: tuple[float, float]
    min_peak_separation_hz: float
    hac_lag_s: float
    confidence: float
    max_frequency_ratio: float
    max_gap_s: float
    max_residual_fraction: float
    max_samples: int
    source: Path | None = None
    #: where ``n_modes`` came from when not from the file (the club's modes, or ``--modes``)
    n_modes_from: str = ""

    @property
    def modes_knob(self) -> str:
        """What sets the number of modes fitted: the settings key, or ``--modes``."""
        return "--modes" if self.n_modes_from else "n_modes"

    def modes_error(self, message: str, fix: int | None = None) -> InputError:
        """An error about the number of modes fitted, naming where that number came from.

        Parameters
        ----------
        message : what is wrong.
        fix : the number of modes that would fit the record, if one would.

        Returns
        -------
        InputError
            Naming key ``n_modes`` of the settings file, or the club or ``--modes`` it came from.
        """
        if not self.n_modes_from:
            return self.error("n_modes", message + ("" if fix is None else f". Set n_modes = {fix}"))
        return InputError(
            f"{message} ({self.n_modes} modes fitted: {self.n_modes_from})"
            + ("" if fix is None else f". Fit --modes {fix}")
        )

    def error(self, key: str, message: str) -> InputError:
        """The error for ``key`` of table ``[fit]``, naming the settings file and the key's line."""
        if self.source is None:
            return InputError(f"ring-down setting {key}: {message}")
        line = line_of(self.source.read_text(), "fit", key)
        return ProblemFileError(self.source, f"fit.{key}", message, line)


def load_ringdown_settings(name_or_path: str | Path = "identify_ringdown") -> RingdownSettings:
    """Read ring-down settings from a problem file (default: the shipped one)."""
    top = open_problem(name_or_path, "an identification settings file")
    path = top.path
    r = top.sub("fit")
    n_modes = r.number("n_modes", positive=True)
    if n_modes != int(n_modes):
        raise r.error("n_modes", f"must be a whole number, got {n_modes}")
    start_raw = r._get("start")
    if start_raw == "auto":
        start = None
    elif isinstance(start_raw, int | float) and not isinstance(start_raw, bool) and start_raw >= 0:
        start = float(start_raw)
    else:
        raise r.error("start", f"must be 'auto' or a time >= 0 in s, got {start_raw!r}")
    band = r.numbers("band_hz", 2, nonneg=True)
    if not band[0] < band[1]:
        raise r.error("band_hz", f"must be [low, high] with low < high, got {list(band)}")
    max_samples = r.number("max_samples", positive=True)
    if max_samples != int(max_samples):
        raise r.error("max_samples", f"must be a whole number, got {max_samples}")
    conf = r.number("confidence", positive=True)
    if conf >= 1:
        raise r.error("confidence", f"must lie in (0, 1), got {conf}")
    settings = RingdownSettings(
        n_modes=int(n_modes),
        resample_rate_hz=r.number("resample_rate_hz", positive=True),
        start=start,
        start_after_peak_s=r.number("start_after_peak_s", nonneg=True),
        duration_s=r.number("duration_s", nonneg=True),
        drift=r.string("drift", ("linear", "constant")),
        band_hz=(band[0], band[1]),
        min_peak_separation_hz=r.number("min_peak_separation_hz", positive=True),
        hac_lag_s=r.number("hac_lag_s", nonneg=True),
        confidence=conf,
        max_frequency_ratio=r.number("max_frequency_ratio", positive=True),
        max_gap_s=r.number("max_gap_s", positive=True),
        max_residual_fraction=r.number("max_residual_fraction", positive=True),
        max_samples=int(max_samples),
        source=path,
    )
    r.finish()
    return settings
