"""Flight-computer target profiles (``configs/targets.yaml``) and HIL-link latencies.

A *target profile* says how the controller would run on a given flight computer: how much
slower it computes than this machine (``compute_time_scale``, applied to the controller's
measured compute time as ``--slowdown`` does), how late it is now and then
(``compute_jitter_ms``), the rate of its control loop (``loop_rate_hz``), and the latency of
its sensor and actuator buses (sensor → controller, controller → actuators), each a mean
and a jitter. ``--target NAME`` on ``foldquad-sitl``, ``foldquad-fc`` and ``foldquad run``
selects one; both processes read the same file, and each applies its part: the controller
the loop rate, the SITL (which owns simulated time) the compute-time delay and the two
latencies.

Both processes import this module (it is plain data), so it lives in the shared core.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from foldquad_core.config import CONFIGS_DIR, ConfigError, load_yaml
from foldquad_core.tunables import read_section, tunable, validate

#: Default target-profile file.
TARGETS_FILE = CONFIGS_DIR / "targets.yaml"
#: Largest latency mean accepted anywhere (sanity bound), ms.
MAX_LATENCY_MS = 1000.0


@dataclass(frozen=True)
class LatencySpec:
    """One HIL-link delay: ``mean_ms`` ± ``jitter_ms``, uniformly distributed.

    Attributes
    ----------
    mean_ms : float
        Mean delay, ms, in [0, 1000].
    jitter_ms : float
        Half-width of the uniform spread, ms; at most ``mean_ms`` (delays are never negative).
    """

    mean_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS, description="mean delay")
    jitter_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                               description="half-width of the uniform spread (<= mean_ms)")

    def __post_init__(self) -> None:
        validate(self)
        if self.jitter_ms > self.mean_ms:
            raise ConfigError("<LatencySpec>", "jitter_ms", self.jitter_ms,
                              f"must be <= mean_ms ({self.mean_ms:g}): delays are mean ± jitter, never negative")

    @property
    def active(self) -> bool:
        return self.mean_ms > 0.0

    def delay_us(self, u: float) -> float:
        """The delay for a uniform draw ``u`` in [0, 1), µs."""
        return (self.mean_ms + self.jitter_ms * (2.0 * u - 1.0)) * 1000.0

    @property
    def max_us(self) -> float:
        return (self.mean_ms + self.jitter_ms) * 1000.0


@dataclass(frozen=True)
class TargetProfile:
    """A flight computer to emulate (one entry of ``configs/targets.yaml``; the keys are the fields).

    Attributes
    ----------
    name, description : str
    compute_time_scale : float
        Each command takes effect this many times the controller's measured compute time
        after its tick (0 = no compute-time emulation: the command acts at the tick, as
        plain lockstep), [0, 1000].
    compute_jitter_ms : float
        An extra compute delay, uniform in [0, this], ms (a flight computer that is late now
        and then; only with ``compute_time_scale`` > 0).
    loop_rate_hz : int
        Control-loop (attitude MPC) rate, Hz; must divide the HIL rate. Below it the
        controller answers the ticks in between with the command it holds.
    sensor_latency_ms, sensor_jitter_ms : float
        Sensor → controller: the estimate and actuator feedback of a tick are the plant's
        ``mean ± jitter`` earlier (:attr:`sensor_latency`).
    actuator_latency_ms, actuator_jitter_ms : float
        Controller → actuators: added to the compute-time delay of every command
        (:attr:`actuator_latency`).
    """

    name: str = "none"
    description: str = tunable("", unit="", description="what this target stands for")
    compute_time_scale: float = tunable(0.0, unit="", min=0.0, max=1000.0,
                                        description="command delay = this x the measured compute time (0 = off)")
    compute_jitter_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                                       description="+ U(0, this) of compute time per command")
    loop_rate_hz: int = tunable(100, unit="Hz", min=1, max=10_000, description="control-loop rate (divides the HIL rate)")
    sensor_latency_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                                       description="sensor-to-controller latency, mean")
    sensor_jitter_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                                      description="sensor-to-controller latency, uniform half-width")
    actuator_latency_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                                         description="controller-to-actuator latency, mean")
    actuator_jitter_ms: float = tunable(0.0, unit="ms", min=0.0, max=MAX_LATENCY_MS,
                                        description="controller-to-actuator latency, uniform half-width")

    def __post_init__(self) -> None:
        validate(self)
        why = _profile_rule(self)
        if why:
            raise ConfigError(f"<TargetProfile {self.name}>", why[0], getattr(self, why[0]), why[1])

    @property
    def sensor_latency(self) -> LatencySpec:
        return LatencySpec(self.sensor_latency_ms, self.sensor_jitter_ms)

    @property
    def actuator_latency(self) -> LatencySpec:
        return LatencySpec(self.actuator_latency_ms, self.actuator_jitter_ms)


def _profile_rule(p) -> tuple[str, str] | None:
    """(key, reason) of the first rule between fields that a profile breaks, else None."""
    for bus in ("sensor", "actuator"):
        mean, jit = getattr(p, f"{bus}_latency_ms"), getattr(p, f"{bus}_jitter_ms")
        if jit > mean:
            return f"{bus}_jitter_ms", f"must be <= {bus}_latency_ms ({mean:g}): delays are mean ± jitter, never negative"
    if p.compute_jitter_ms > 0 and p.compute_time_scale == 0:
        return "compute_jitter_ms", "needs compute_time_scale > 0 (it jitters the compute time)"
    return None


def load_targets(path: str | Path = TARGETS_FILE) -> dict[str, TargetProfile]:
    """All profiles of a targets file, validated.

    Raises
    ------
    ConfigError
        Naming the file, the key (``targets.NAME.KEY``) and the bad value.
    """
    root = load_yaml(path)
    root.check_known(("targets",))
    sec = root.section("targets")
    if not sec.data:
        raise root.error("targets", sec.data, "no target profile defined")
    out: dict[str, TargetProfile] = {}
    for name in sec.data:
        if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
            raise sec.error(str(name), name, "a target name is letters, digits, '-' and '_'")
        t = sec.section(name)
        values = read_section(TargetProfile, t)
        why = _profile_rule(SimpleNamespace(**values))
        if why:
            raise t.error(why[0], values[why[0]], why[1])
        out[name] = TargetProfile(name=name, **values)
    return out


def select_target(name: str, path: str | Path = TARGETS_FILE) -> TargetProfile:
    """The profile called ``name``.

    Raises
    ------
    ConfigError
        A bad file, or an unknown name (the message lists the known ones).
    """
    targets = load_targets(path)
    if name not in targets:
        raise ConfigError(str(path), "targets", name, f"unknown target (known: {', '.join(targets)})")
    return targets[name]


def check_loop_rate(target: TargetProfile, hil_rate_hz: int, file: str | Path = TARGETS_FILE) -> int:
    """HIL ticks per control step (the loop rate must divide the HIL rate).

    Raises
    ------
    ConfigError
        Naming ``targets.NAME.loop_rate_hz``.
    """
    if target.loop_rate_hz > hil_rate_hz or hil_rate_hz % target.loop_rate_hz:
        raise ConfigError(str(file), f"targets.{target.name}.loop_rate_hz", target.loop_rate_hz,
                          f"must divide the HIL rate link.hil_rate_hz ({hil_rate_hz} Hz)")
    return hil_rate_hz // target.loop_rate_hz


@dataclass(frozen=True)
class HilTiming:
    """The timing emulation of one run: a target profile with the command line's overrides.

    Attributes
    ----------
    target : str or None
    slowdown : float or None
        Compute-time scale (None = not emulated).
    compute_jitter_ms : float
    loop_rate_hz : int or None
        None = the HIL rate.
    sensor_latency, actuator_latency : LatencySpec
    """

    target: str | None = None
    slowdown: float | None = None
    compute_jitter_ms: float = 0.0
    loop_rate_hz: int | None = None
    sensor_latency: LatencySpec = LatencySpec()
    actuator_latency: LatencySpec = LatencySpec()

    @property
    def active(self) -> bool:
        return (self.slowdown is not None or self.sensor_latency.active or self.actuator_latency.active
                or self.loop_rate_hz is not None)


def resolve_hil_timing(target: str | None = None, targets_file: str | Path = TARGETS_FILE, *,
                       slowdown: float | None = None, compute_jitter_ms: float | None = None,
                       sensor_latency_ms: float | None = None, sensor_jitter_ms: float | None = None,
                       actuator_latency_ms: float | None = None,
                       actuator_jitter_ms: float | None = None) -> HilTiming:
    """The target's values (none: all off), each replaced by the option given explicitly.

    Raises
    ------
    ConfigError
        Bad targets file or unknown target (listing the known ones).
    ValueError
        A bad option, naming it (``--sensor-jitter-ms ...``).
    """
    prof = select_target(target, targets_file) if target is not None else TargetProfile("none")

    def opt(name: str, v: float | None, default: float) -> float:
        if v is None:
            return default
        if not (isinstance(v, (int, float)) and 0.0 <= v <= MAX_LATENCY_MS):
            raise ValueError(f"--{name}: {v!r} must be in [0, {MAX_LATENCY_MS:g}]")
        return float(v)

    if slowdown is not None and not (0.0 <= slowdown <= 1000.0):
        raise ValueError(f"--slowdown: {slowdown!r} must be in [0, 1000]")
    scale = slowdown if slowdown is not None else (prof.compute_time_scale or None)
    cj = opt("compute-jitter-ms", compute_jitter_ms, prof.compute_jitter_ms)
    if cj > 0 and not scale:
        raise ValueError(f"--compute-jitter-ms: {cj:g} needs a compute-time scale (--slowdown F > 0 or a target's "
                         f"compute_time_scale)")
    lat = {}
    for bus, mean, jit, spec in (("sensor", sensor_latency_ms, sensor_jitter_ms, prof.sensor_latency),
                                 ("actuator", actuator_latency_ms, actuator_jitter_ms, prof.actuator_latency)):
        m = opt(f"{bus}-latency-ms", mean, spec.mean_ms)
        j = opt(f"{bus}-jitter-ms", jit, spec.jitter_ms)
        if j > m:
            raise ValueError(f"--{bus}-jitter-ms: {j:g} must be <= the {bus} latency ({m:g} ms): delays are "
                             f"mean ± jitter, never negative")
        lat[bus] = LatencySpec(m, j)
    return HilTiming(target, scale, cj, prof.loop_rate_hz if target is not None else None,
                     lat["sensor"], lat["actuator"])


__all__ = ["HilTiming", "LatencySpec", "MAX_LATENCY_MS", "TARGETS_FILE", "TargetProfile", "check_loop_rate", "load_targets",
           "resolve_hil_timing", "select_target"]
