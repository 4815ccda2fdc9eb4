"""The C loop from Python: the software-in-the-loop library through ctypes, and the Python closed
loop in the C loop's log channels (the twin it is checked against)."""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..impedance import EmulationResult, ImpedanceConfig
from ..model import check_layout
from ..params import Subject
from ..sensors import sensor_functions
from .building import Build
from .config import CHANNELS, CLEAN_ENDS, FAULT_KINDS, MAX_RUN_S
from .emit import plant_layout

__all__ = ["Fault", "SilLibrary", "SilRun", "emulation_log_columns"]

_NCH = len(CHANNELS)
_I64P, _F64P = ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(ctypes.c_double)


class _Fault(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int64), ("channel", ctypes.c_int64), ("tick", ctypes.c_int64),
                ("value", ctypes.c_double)]  # fmt: skip


class _Limits(ctypes.Structure):
    _fields_ = [
        ("ch_min", ctypes.c_double * _NCH), ("ch_max", ctypes.c_double * _NCH),
        ("max_step", ctypes.c_double * _NCH), ("stuck_mask", ctypes.c_int64), ("stuck_ticks", ctypes.c_int64),
        ("stuck_min_command", ctypes.c_double), ("omega_ref_max", ctypes.c_double),
        ("deadline_ns", ctypes.c_int64), ("max_missed_streak", ctypes.c_int64),
    ]  # fmt: skip


class _Report(ctypes.Structure):
    _fields_ = [
        (n, ctypes.c_int64)
        for n in ("reason", "channel", "stop_tick", "n_logged", "ticks_run", "deadline_misses", "max_streak")
    ]


class _Options(ctypes.Structure):
    _fields_ = [
        ("n_ticks", ctypes.c_int64), ("realtime", ctypes.c_int64),
        ("noise", _F64P), ("n_noise", ctypes.c_int64),
        ("late_ns", _I64P), ("n_late", ctypes.c_int64), ("faults", ctypes.POINTER(_Fault)),
        ("n_faults", ctypes.c_int64), ("p", _F64P), ("limits", ctypes.POINTER(_Limits)),
        ("log_path", ctypes.c_char_p), ("wake_ns", _I64P), ("done_ns", _I64P), ("release_ns", _I64P),
        ("x_final", _F64P), ("rows", ctypes.c_void_p),
    ]  # fmt: skip


@dataclass(frozen=True)
class Fault:
    """A sensor fault to inject: ``kind`` in :data:`FAULT_KINDS`, ``channel`` in :data:`CHANNELS`,
    from ``tick`` on (``'nan'``: at that tick only); ``value`` is the offset of ``'offset'``.
    ``'io_error'``: ``read_sensors`` fails (the device of ``channel``); the loop sees only the
    failure, so the stop reports no channel."""

    kind: str
    channel: str
    tick: int
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise InputError(f"fault kind must be one of {list(FAULT_KINDS)}, got {self.kind!r}")
        if self.channel not in CHANNELS:
            raise InputError(f"fault channel must be one of {list(CHANNELS)}, got {self.channel!r}")
        if isinstance(self.tick, bool) or not isinstance(self.tick, int | np.integer) or self.tick < 0:
            raise InputError(f"fault tick must be a whole number >= 0, got {self.tick!r}")


@dataclass(frozen=True)
class SilRun:
    """What one software-in-the-loop run of the C loop did (times in ns)."""

    reason: str
    code: int
    channel: str | None
    stop_tick: int
    n_logged: int
    ticks_run: int
    deadline_misses: int
    max_streak: int
    log_path: Path | None
    release_ns: np.ndarray = field(repr=False)
    wake_ns: np.ndarray = field(repr=False)
    done_ns: np.ndarray = field(repr=False)
    x_final: np.ndarray = field(repr=False)

    @property
    def safe_stop(self) -> bool:
        """The envelope stopped the run (``gs_sil`` exits 1); else the swing completed or the
        run was shorter than the swing."""
        return self.reason not in CLEAN_ENDS


def _pointer(a: np.ndarray | None, ctype: type) -> ctypes._Pointer | None:
    return None if a is None else a.ctypes.data_as(ctypes.POINTER(ctype))


class SilLibrary:
    """The C loop on the generated plant, from a build's ``libgs_sil.so`` (ctypes)."""

    def __init__(self, built: Build):
        self.build = built
        self._lib = ctypes.CDLL(str(built.library))
        self._lib.gs_sil_run.argtypes = [ctypes.POINTER(_Options), ctypes.POINTER(_Report)]
        self._lib.gs_sil_run.restype = ctypes.c_int
        self._lib.gs_sil_abi.argtypes = [ctypes.c_int64]
        self._lib.gs_sil_abi.restype = ctypes.c_int64
        self._lib.gs_reason_name.argtypes = [ctypes.c_int64]
        self._lib.gs_reason_name.restype = ctypes.c_char_p
        self._lib.gs_channel_name.argtypes = [ctypes.c_int64]
        self._lib.gs_channel_name.restype = ctypes.c_char_p
        self._lib.gs_limits_default.argtypes = [ctypes.POINTER(_Limits)]
        self._check_abi()
        #: The most ticks one run takes (GS_MAX_TICKS: :data:`MAX_RUN_S` at the loop's rate).
        self.max_ticks = int(self._lib.gs_sil_abi(7))

    def _check_abi(self) -> None:
        sizes = [ctypes.sizeof(s) for s in (_Options, _Report, _Limits, _Fault)]
        lay = self.build.code.layout
        want = [*sizes, lay.nx, lay.n_params, _NCH]
        got = [self._lib.gs_sil_abi(i) for i in range(len(want))]
        if got != want:
            raise RuntimeError(
                f"{self.build.library}: its structs or sizes {got} are not this loader's {want}"
            )

    def reason_name(self, code: int) -> str:
        """The C library's name of a stop-reason code."""
        return self._lib.gs_reason_name(code).decode()

    def channel_name(self, channel: int) -> str:
        """The C library's name of a channel index."""
        return self._lib.gs_channel_name(channel).decode()

    def default_limits(self) -> dict[str, object]:
        """The safety thresholds baked from the problem file (channel arrays in counts, N, N m)."""
        lim = _Limits()
        self._lib.gs_limits_default(ctypes.byref(lim))
        return {name: (np.array(v[:]) if name.startswith(("ch_", "max_step")) else v)
                for name, v in ((n, getattr(lim, n)) for n, _ in _Limits._fields_)}  # fmt: skip

    def run(
        self,
        n_ticks: int,
        *,
        realtime: bool = False,
        noise: np.ndarray | None = None,
        late_ns: np.ndarray | None = None,
        faults: Sequence[Fault] = (),
        limits: Mapping[str, object] | None = None,
        p: np.ndarray | None = None,
        log_path: str | Path | None = None,
    ) -> SilRun:
        """Run ``n_ticks`` ticks of the C loop on the generated plant.

        Parameters
        ----------
        n_ticks : ticks to run, at most :attr:`max_ticks`. The controller runs the swing's first
            ``run_ticks`` of them (``swing_complete``), or all of fewer (``short_run``); the
            loop keeps its period to the end, braking after the swing or a safe stop.
        realtime : sleep on CLOCK_MONOTONIC (default: the virtual clock, no sleeping).
        noise : (3, n) noise of (Fn, TX, TY), as :func:`~golfswing_ocp.sensors.force_noise`.
        late_ns : virtual clock: how long each tick's work takes until its command (ns).
        faults : sensor faults to inject, each at a tick the envelope checks (below
            ``min(n_ticks, run_ticks)``; a later one is refused, as it would never happen).
        limits : thresholds replacing the problem file's (names of :meth:`default_limits`).
        p : the plant's model parameter vector (default: the robot's).
        log_path : where the C loop writes its golfswing-log/1 file.
        """
        if not 1 <= n_ticks <= self.max_ticks:
            raise InputError(
                f"n_ticks must be in 1..{self.max_ticks} (GS_MAX_TICKS, {MAX_RUN_S:g} s at the loop's rate), "
                f"got {n_ticks}"
            )
        # the envelope checks the controller's ticks only: a later fault would silently not happen
        checked = min(n_ticks, self.build.code.run_ticks)
        for f in faults:
            if f.tick >= checked:
                raise InputError(
                    f"fault {f.kind}:{f.channel}:{f.tick}: tick {f.tick} is beyond the run: the envelope "
                    f"checks ticks 0..{checked - 1} (the swing is {self.build.code.run_ticks} ticks, "
                    f"GS_RUN_TICKS; this run {n_ticks}, n_ticks)"
                )
        lim = _Limits()
        self._lib.gs_limits_default(ctypes.byref(lim))
        for name, value in (limits or {}).items():
            if name not in dict(_Limits._fields_):
                raise InputError(f"unknown safety limit {name!r}; known: {[n for n, _ in _Limits._fields_]}")
            if isinstance(value, np.ndarray | list | tuple):
                getattr(lim, name)[:] = [float(v) for v in value]
            else:
                setattr(lim, name, value)
        noise_c = None if noise is None else np.ascontiguousarray(np.asarray(noise, dtype=float).T)
        late_c = None if late_ns is None else np.ascontiguousarray(late_ns, dtype=np.int64)
        p_c = None if p is None else np.ascontiguousarray(p, dtype=float)
        if p_c is not None:
            check_layout(self.build.code.layout, p_c, "the plant's parameter vector p")
        faults_c = (_Fault * max(len(faults), 1))(
            *(_Fault(FAULT_KINDS[f.kind], CHANNELS.index(f.channel), f.tick, f.value) for f in faults)
        )
        times = [np.zeros(n_ticks, dtype=np.int64) for _ in range(3)]
        x_final = np.zeros(self.build.code.layout.nx)
        opt = _Options(
            n_ticks=n_ticks, realtime=int(realtime),
            noise=_pointer(noise_c, ctypes.c_double), n_noise=0 if noise_c is None else noise_c.shape[0],
            late_ns=_pointer(late_c, ctypes.c_int64), n_late=0 if late_c is None else late_c.size,
            faults=faults_c, n_faults=len(faults), p=_pointer(p_c, ctypes.c_double),
            limits=ctypes.pointer(lim),
            log_path=None if log_path is None else str(log_path).encode(),
            release_ns=_pointer(times[0], ctypes.c_int64), wake_ns=_pointer(times[1], ctypes.c_int64),
            done_ns=_pointer(times[2], ctypes.c_int64), x_final=_pointer(x_final, ctypes.c_double), rows=None,
        )  # fmt: skip
        rep = _Report()
        if self._lib.gs_sil_run(ctypes.byref(opt), ctypes.byref(rep)) < 0:
            raise OSError(f"the SIL run failed (out of memory, or cannot write {log_path})")
        n = rep.ticks_run
        return SilRun(
            reason=self.reason_name(rep.reason), code=rep.reason,
            channel=None if rep.channel < 0 else CHANNELS[rep.channel], stop_tick=rep.stop_tick,
            n_logged=rep.n_logged, ticks_run=n,
            deadline_misses=rep.deadline_misses, max_streak=rep.max_streak,
            log_path=None if log_path is None else Path(log_path),
            release_ns=times[0][:n], wake_ns=times[1][:n], done_ns=times[2][:n], x_final=x_final,
        )  # fmt: skip


def emulation_log_columns(
    run: EmulationResult, config: ImpedanceConfig, robot: Subject
) -> dict[str, np.ndarray]:
    """The Python closed loop (:func:`~golfswing_ocp.impedance.emulate`) as the C loop logs it.

    Channels of :data:`LOG_COLUMNS` at each tick: the angles the controller reconstructs from
    the counts, the motor torque averaged over the period before the tick (0 at the first),
    the command, and the force samples the controller was given.
    """
    sf = sensor_functions(config.sensors, plant_layout(robot))
    n = run.t_ticks.size
    theta, beta = (
        np.array(a).ravel() for a in sf.angles.map(n)(run.ticks["theta_counts"], run.ticks["beta_counts"])
    )
    m = round(config.sensors.sample_time / robot.swing.dt)
    tau1 = np.zeros(n)
    tau1[1:] = run.tau[: m * (n - 1)].reshape(n - 1, m).mean(axis=1)
    return {
        "t": run.t_ticks, "theta": theta, "beta": beta, "tau1": tau1, "omega_ref": run.ticks["omega_ref"],
        "Fn": run.ticks["Fn"], "TX": run.ticks["TX"], "TY": run.ticks["TY"],
    }  # fmt: skip
