"""``foldquad run``: the SITL and the controller as two OS processes over the HIL link.

Also home of :class:`LinkConfig`, the ``link`` section of ``configs/sitl.yaml`` that both
processes read (they must agree on scaling, tick rate and address).

Flow of a run: find a free instance, start ``foldquad-sitl`` and ``foldquad-fc`` under a
:class:`~foldquad.process_supervisor.Supervisor`, wait for both to finish, then merge the
SITL's per-tick log (truth, estimate, actuators) with the controller's (references,
commands, solve and compute times) by tick into ``timeseries.csv`` and build
``summary.json`` with :func:`foldquad.closed_loop.summarize` plus ``mode`` and ``timing``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foldquad.config import CONFIGS_DIR, ConfigError, Section, load_yaml
from foldquad.hil_codec import HilLinkScaling

#: Default link/simulator config file.
SITL_CONFIG_FILE = CONFIGS_DIR / "sitl.yaml"
#: Exit code of either process when the peer vanished (link closed without the
#: end-of-run heartbeat): the other process is the one to blame.
EXIT_PEER_LOST = 4
#: Exit code for a config or usage error (as the ``foldquad`` command).
EXIT_USAGE = 2


@dataclass(frozen=True)
class LinkConfig:
    """The ``link`` section of ``configs/sitl.yaml`` (shared by both processes).

    Attributes
    ----------
    bind_address : str
        SITL server address (port 4560 + instance).
    hil_rate_hz : int
        HIL tick rate, Hz.
    connect_timeout_s, accept_timeout_s : float
        Controller connection retry window; SITL wait for the controller, s.
    spin_s : float
        Receive busy-poll before sleeping, s (``MavlinkStream(spin_s=)``).
    scaling : HilLinkScaling
        HIL_ACTUATOR_CONTROLS normalisation.
    file : str
        The file it came from (for messages).
    """

    bind_address: str
    hil_rate_hz: int
    connect_timeout_s: float
    accept_timeout_s: float
    spin_s: float
    scaling: HilLinkScaling
    file: str

    @property
    def tick_us(self) -> int:
        return 1_000_000 // self.hil_rate_hz


def load_link_config(path: str | Path = SITL_CONFIG_FILE) -> tuple[LinkConfig, Section]:
    """Read and validate the ``link`` section; returns it and the root section."""
    root = load_yaml(path)
    root.check_known(("link", "sitl"))
    sec = root.section("link")
    sec.check_known(("bind_address", "hil_rate_hz", "connect_timeout_s", "accept_timeout_s", "spin_s",
                     "scaling"))
    rate = sec.int("hil_rate_hz", 100, min=1, max=10_000)
    if 1_000_000 % rate:
        raise sec.error("hil_rate_hz", rate, "must divide 1 000 000 (whole microseconds per tick)")
    return LinkConfig(
        bind_address=sec.str("bind_address", "127.0.0.1"),
        hil_rate_hz=rate,
        connect_timeout_s=sec.float("connect_timeout_s", 30.0, min=0.0, min_exclusive=True),
        accept_timeout_s=sec.float("accept_timeout_s", 60.0, min=0.0, min_exclusive=True),
        spin_s=sec.float("spin_s", 0.0, min=0.0, max=0.1),
        scaling=HilLinkScaling.from_section(sec.section("scaling")),
        file=root.file,
    ), root


def check_scaling_against(link: LinkConfig, max_total_thrust_n: float, torque_limit_nm) -> None:
    """Both ends check that the link scaling matches the airframe and the attitude MPC.

    Raises
    ------
    ConfigError
        ``thrust_max_n`` ≠ 4 × motor maximum, or a ``torque_max_nm`` below the MPC's limit
        (commands inside the MPC's limit would be clamped by the SITL).
    """
    s = link.scaling
    if abs(s.thrust_max_n - max_total_thrust_n) > 1e-9:
        raise ConfigError(link.file, "link.scaling.thrust_max_n", s.thrust_max_n,
                          f"must equal 4 x motor_thrust_max_n of the airframe ({max_total_thrust_n} N)")
    for i, (t, lim) in enumerate(zip(s.torque_max_nm, torque_limit_nm)):
        if t + 1e-12 < float(lim):
            raise ConfigError(link.file, f"link.scaling.torque_max_nm[{i}]", t,
                              f"is below the attitude MPC's torque limit {float(lim)} N m")


def peak_rss_mb(pid: int | str = "self") -> float | None:
    """Peak resident set size (VmHWM) of a process from /proc, MB (None where unavailable)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        return None
    return None


# ======================================================================================
# Running both processes
# ======================================================================================
@dataclass
class MavlinkRunResult:
    """Outcome of :func:`run_mavlink`.

    Attributes
    ----------
    ok : bool
        Both processes finished normally and the logs were merged.
    message : str
        One line: what happened (names the failing process and why).
    out_dir : Path
    summary : dict or None
        The ``summary.json`` contents (None when the run failed).
    failed : str or None
        ``"fc"`` or ``"sitl"`` when one of them failed.
    details : str
        The failing child's report with the tail of its log.
    """

    ok: bool
    message: str
    out_dir: Path
    summary: dict | None = None
    failed: str | None = None
    details: str = ""


ROLE = {"sitl": "the simulator (foldquad-sitl)", "fc": "the controller (foldquad-fc)"}


def child_argv(name: str, args: list[str]) -> list[str]:
    """Command line of a child: the module with this interpreter (works without the scripts)."""
    module = "foldquad_sitl.sitl_process" if name == "sitl" else "firmware_model.fc_process"
    return [sys.executable, "-m", module, *args]


def run_mavlink(scenario_name: str | Path = "hover", out_dir: str | Path | None = None, *,
                seed: int | None = None, realtime: bool = False, slowdown: float | None = None,
                latency_ms: float | None = None, duration_s: float | None = None, speed: str = "max",
                config: str | Path = SITL_CONFIG_FILE, model_mode: str | None = None,
                timeout_s: float | None = None, on_started=None) -> MavlinkRunResult:
    """Fly a scenario through two processes over the HIL link and write the run folder.

    Parameters
    ----------
    scenario_name : str or path
    out_dir : path, optional
        Default ``runs/run-<scenario>``.
    seed : int, optional
        Default: the scenario's.
    realtime : bool
        Real-time mode instead of lockstep.
    slowdown, latency_ms : float, optional
        Hardware-like actuator delay in lockstep (exclusive).
    duration_s : float, optional
        Override the scenario duration (tests).
    speed : str
        Lockstep speed factor (``max`` for batch runs).
    timeout_s : float, optional
        Wall-time limit for the whole run (default: generous, from the duration).
    on_started : callable, optional
        Called with ``{name: pid}`` once both are running (tests use it to kill one).

    Raises
    ------
    ConfigError
        Bad scenario or config (before anything is started).
    """
    from foldquad.airframe import load_airframe
    from foldquad.process_supervisor import Supervisor, find_free_instance
    from foldquad.scenario import load_scenario

    link, _ = load_link_config(config)
    airframe = load_airframe()
    scenario = load_scenario(scenario_name, airframe.formation_names)
    if duration_s is not None:
        from dataclasses import replace
        scenario = replace(scenario, duration_s=float(duration_s))
    seed = scenario.seed if seed is None else int(seed)
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"run-{scenario.name}"
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("summary.json", "timeseries.csv", "sitl_log.npz", "fc_log.npz", "sitl_summary.json",
                  "fc_summary.json"):
        (out / stale).unlink(missing_ok=True)
    instance = find_free_instance(link.bind_address)
    common = ["--config", str(config), "--instance", str(instance), "--scenario", str(scenario.file),
              "--out", str(out), "--duration-s", repr(scenario.duration_s)]
    sitl_args = [*common, "--seed", str(seed)]
    fc_args = list(common)
    if realtime:
        sitl_args.append("--realtime")
        fc_args.append("--realtime")
    else:
        sitl_args += ["--speed", str(speed)]
    if slowdown is not None:
        sitl_args += ["--slowdown", repr(float(slowdown))]
        fc_args.append("--report-compute")
    if latency_ms is not None:
        sitl_args += ["--latency-ms", repr(float(latency_ms))]
    if model_mode is not None:
        fc_args += ["--mode", model_mode]
    if timeout_s is None:
        timeout_s = 120.0 + (2.0 if realtime else 10.0) * scenario.duration_s
    t0 = time.perf_counter()
    with Supervisor(out, log_tail_lines=8) as sup:
        pids = {"sitl": sup.start("sitl", child_argv("sitl", sitl_args)),
                "fc": sup.start("fc", child_argv("fc", fc_args))}
        (out / "processes.json").write_text(json.dumps({"instance": instance, "pids": pids}) + "\n")
        if on_started is not None:
            on_started(pids)
        outcome = sup.run(timeout_s=timeout_s, linger_s=5.0, grace_s=1.0)
    total_wall = time.perf_counter() - t0
    if not outcome.ok:
        # The process that died first is the culprit; its peer then exits with
        # EXIT_PEER_LOST (link closed) and may be reaped first, so skip those.
        bad = [e for e in outcome.exits if not e.ok and not e.stopped_by_supervisor]
        primary = [e for e in bad if e.returncode != EXIT_PEER_LOST] or bad
        culprit = primary[0] if primary else outcome.failed
        if culprit is None:
            return MavlinkRunResult(False, outcome.message, out)
        msg = f"{ROLE.get(culprit.name, culprit.name)}: {culprit.reason}"
        return MavlinkRunResult(False, msg, out, failed=culprit.name, details=culprit.describe())
    summary = merge_run(out, scenario, seed, link, realtime=realtime, slowdown=slowdown,
                        model_mode=model_mode)
    summary["total_wall_time_s"] = round(total_wall, 3)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return MavlinkRunResult(True, "both processes finished normally", out, summary)


def merge_run(out: Path, scenario, seed: int, link: LinkConfig, *, realtime: bool,
              slowdown: float | None, model_mode: str | None) -> dict:
    """Merge ``sitl_log.npz`` and ``fc_log.npz`` by tick; write timeseries.csv; return the summary."""
    from foldquad.closed_loop import _NUMERIC, RunLog, summarize, write_run
    from firmware_model.flight_controller import ControllerTuning

    sitl_npz = np.load(out / "sitl_log.npz")
    fc_npz = np.load(out / "fc_log.npz")
    sitl_sum = json.loads((out / "sitl_summary.json").read_text())
    fc_sum = json.loads((out / "fc_summary.json").read_text())
    s_cols = {c: i for i, c in enumerate(sitl_npz["columns"].tolist())}
    f_cols = {c: i for i, c in enumerate(fc_npz["columns"].tolist())}
    sd, fd = sitl_npz["data"], fc_npz["data"]
    models = fc_npz["models"].tolist()
    n = sd.shape[0]
    t_us = sd[:, s_cols["t_us"]].astype(np.int64)
    # map every controller row to its tick (realtime: some ticks have none)
    fc_row = np.full(n, -1, dtype=np.int64)
    if fd.size:
        k = (fd[:, f_cols["t_us"]].astype(np.int64) // link.tick_us)
        good = (k >= 0) & (k < n)
        fc_row[k[good]] = np.nonzero(good)[0]
    have = fc_row >= 0

    def fc_col(name: str) -> np.ndarray:
        v = np.full(n, np.nan)
        v[have] = fd[fc_row[have], f_cols[name]]
        return v

    steps = sitl_sum["physics_rate_hz"] // link.hil_rate_hz
    # the same float expression as Simulator.time_s, so time masks match `foldquad sim`
    cols = {"t_s": (np.arange(n) * steps) * (1.0 / sitl_sum["physics_rate_hz"])}
    for c in ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
              "p_rad_s", "q_rad_s", "r_rad_s", "est_x_m", "est_y_m", "est_z_m", "est_roll_rad",
              "est_pitch_rad", "est_yaw_rad", "motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n",
              "arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad"):
        cols[c] = sd[:, s_cols[c]].copy()
    for c in ("ref_x_m", "ref_y_m", "ref_z_m", "ref_vx_m_s", "ref_vy_m_s", "ref_vz_m_s", "ref_roll_rad",
              "ref_pitch_rad", "ref_yaw_rad", "att_solve_us", "pos_solve_us"):
        cols[c] = fc_col(c)
    # commands: the controller's output where it answered that tick, else what the SITL applied
    for c, s in (("thrust_cmd_n", "applied_thrust_n"), ("torque_cmd_x_nm", "applied_torque_x_nm"),
                 ("torque_cmd_y_nm", "applied_torque_y_nm"), ("torque_cmd_z_nm", "applied_torque_z_nm")):
        v = fc_col(c)
        v[~have] = sd[~have, s_cols[s]]
        cols[c] = v
    assert set(cols) == set(_NUMERIC)
    formation, last = [], models[0] if models and models[0] else "-"
    mi = fc_col("model_index")
    for k in range(n):
        if have[k]:
            last = models[int(mi[k])]
        formation.append(last)
    c = sitl_sum["counters"]
    errors = list(fc_sum["errors"])
    if c["rejected_channels"]:
        errors.append(f"the SITL rejected {c['rejected_channels']} non-finite actuator channels")
    log = RunLog(cols, formation, fc_sum["formation_segments"], fc_sum["waypoints_total"],
                 fc_sum["waypoints_reached"], fc_sum["attitude_failures"], fc_sum["position_failures"],
                 errors)
    tuning = ControllerTuning.load(model_mode=model_mode)
    summary = summarize(log, scenario, mode="realtime" if realtime else "lockstep",
                        model_mode=fc_sum["model_mode"], wall_time_s=sitl_sum["wall_time_s"], seed=seed,
                        torque_limit_nm=float(max(tuning.attitude.torque_limit_nm)),
                        torque_rate_limit_nm=float(max(tuning.attitude.torque_rate_limit_nm)))
    write_run(out, log, summary)
    cu = fd[:, f_cols["compute_us"]] if fd.size else np.zeros(0)
    factor = 1.0 if slowdown is None else float(slowdown)
    late = (c["late_replies"] + c["missing_replies"]) if realtime else c["stale_replies"]
    summary["timing"] = {
        "compute_p50_us": fc_sum["compute_p50_us"], "compute_p99_us": fc_sum["compute_p99_us"],
        "compute_max_us": fc_sum["compute_max_us"],
        "deadline_misses": int(np.sum(cu * factor > link.tick_us)),
        "tick_jitter_p50_us": sitl_sum["tick_jitter_p50_us"],
        "tick_jitter_p99_us": sitl_sum["tick_jitter_p99_us"],
        "late_actuator_msgs": int(late),
        "slowdown": slowdown,
    }
    summary["link"] = {"sitl_counters": c, "sitl_stream": sitl_sum["link"], "fc_counters": fc_sum["counters"],
                       "lockstep_start_tick": sitl_sum["lockstep_start_tick"]}
    summary["processes"] = {"sitl": {"peak_rss_mb": sitl_sum.get("peak_rss_mb"),
                                     "profile_s": sitl_sum["profile_s"]},
                            "fc": {"peak_rss_mb": fc_sum.get("peak_rss_mb"), "profile_s": fc_sum["profile_s"]}}
    return summary


def run_command(args: argparse.Namespace) -> int:
    """``foldquad run``: returns the exit code (1 = a process failed or acceptance failed)."""
    from foldquad.closed_loop import check_acceptance
    from foldquad.scenario import load_scenario
    from foldquad.airframe import load_airframe
    from foldquad.sim_cli import print_summary

    if args.slowdown is not None and args.latency_ms is not None:
        print("foldquad run: --slowdown and --latency-ms are exclusive", file=sys.stderr)
        return EXIT_USAGE
    if args.realtime and (args.slowdown is not None or args.latency_ms is not None):
        print("foldquad run: --slowdown/--latency-ms apply to lockstep only", file=sys.stderr)
        return EXIT_USAGE
    res = run_mavlink(args.scenario, args.out, seed=args.seed, realtime=args.realtime, slowdown=args.slowdown,
                      latency_ms=args.latency_ms, duration_s=args.duration_s, speed=args.speed,
                      model_mode=args.mode)
    if not res.ok:
        print(f"foldquad run: FAILED: {res.message}", file=sys.stderr)
        if res.details:
            print(res.details, file=sys.stderr)
        print(f"foldquad run: logs in {res.out_dir}/ (sitl.log, fc.log)", file=sys.stderr)
        return 1
    s = res.summary
    print_summary(s, None)
    t = s["timing"]
    print(f"  timing ({s['mode']}): controller compute p50 {t['compute_p50_us']} p99 {t['compute_p99_us']} "
          f"max {t['compute_max_us']} us, deadline misses {t['deadline_misses']}, tick jitter p99 "
          f"{t['tick_jitter_p99_us']} us, late/missing actuator messages {t['late_actuator_msgs']}")
    print(f"results in {res.out_dir}/ (summary.json, timeseries.csv, sitl.log, fc.log)")
    airframe = load_airframe()
    scenario = load_scenario(args.scenario, airframe.formation_names)
    fails = check_acceptance(s, scenario)
    if fails:
        print("acceptance FAILED: " + "; ".join(fails), file=sys.stderr)
        return 1
    print("acceptance: PASS")
    return 0


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``foldquad run`` (registered by foldquad/cli.py)."""
    p.add_argument("--scenario", default="hover", help="scenario name in configs/scenarios or a YAML path")
    p.add_argument("--out", help="output folder (default runs/run-<scenario>)")
    p.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument("--slowdown", type=float, help="actuator delay = controller compute time x F (lockstep)")
    p.add_argument("--latency-ms", type=float, help="fixed actuator delay, ms (lockstep)")
    p.add_argument("--speed", default="max", help="lockstep speed factor: 1, N or max (default max)")
    p.add_argument("--duration-s", type=float, help="override the scenario duration")
    p.add_argument("--mode", choices=("switching", "lpv"), help="attitude-MPC model mode (default: tuning)")
