"""The scripts in ``tools/``: each runs with ``--help``, refuses bad input with exit 2, and
flies (or fits) for real.

The ground-station scripts (``fly_mission``, ``cycle_formations``, ``sweep_arm_angles``) run
as programs against the real vehicle — ``foldquad-sitl`` + ``foldquad-fc`` lockstep at
``--speed max`` on a free instance (:func:`test_clients.running_vehicle`), talking on the
vehicle's API port — while an observer on the vehicle's ground-station link records what
the vehicle itself reports. Each flight is short (1 m legs at 1 m altitude, ~20-45 s of
simulation, a few seconds of wall time).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from foldquad import gcs
from foldquad_core.airframe import load_airframe
from foldquad_core.geometry import hover_thrusts_n
from test_clients import Vehicle, free_udp_port, running_vehicle

REPO = Path(__file__).resolve().parent.parent
TOOLS = REPO / "tools"
GCS_SCRIPTS = ("fly_mission.py", "cycle_formations.py", "sweep_arm_angles.py")
OFFLINE_SCRIPTS = ("identify_attitude.py", "fit_airframe.py", "tune_pid.py", "morph_torque.py",
                   "lockstep_critical_path.py", "controller_parts_cpu.py", "lockstep_pipeline_ab.py")
FORMATIONS_DEG = {n: tuple(math.degrees(a) for a in v) for n, v in gcs.airframe_formations().items()}


def tool(name: str, *argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOLS / name), *argv], capture_output=True, text=True,
                          timeout=timeout_s, cwd=REPO)


def fly_tool(v: Vehicle, name: str, *argv: str, timeout_s: float = 120.0) -> tuple[int, str, str, list]:
    """Run a ground-station script against the vehicle's API port; meanwhile the observer
    keeps receiving. Returns (exit code, stdout, stderr, every ACTUATOR_OUTPUT_STATUS the
    observer saw as (vehicle time s, thrusts N, arm angles deg))."""
    p = subprocess.Popen([sys.executable, str(TOOLS / name), "--url", f"udpin:127.0.0.1:{v.api_remote_port}",
                          "--heartbeat-timeout", "30", *argv],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    seen = []
    t0 = time.monotonic()
    try:
        while p.poll() is None and time.monotonic() - t0 < timeout_s:
            m = v.observer.recv(0.2)
            if m is not None and m.get_type() == "ACTUATOR_OUTPUT_STATUS":
                a = list(m.actuator)
                seen.append((m.time_usec * 1e-6, a[0:4], [math.degrees(x) for x in a[4:8]]))
    finally:
        if p.poll() is None:
            p.kill()
    out, err = p.communicate(timeout=10)
    return p.returncode, out, err, seen


def close_to(angles_deg, target_deg, tol_deg: float = 1.0) -> bool:
    return max(abs(a - b) for a, b in zip(angles_deg, target_deg)) <= tol_deg


# ======================================================================================
# Every script: --help, the shared options, bad input
# ======================================================================================
def test_every_script_runs_with_help():
    # all at once: each is a fresh interpreter importing the project (~1-2 s each)
    names = GCS_SCRIPTS + OFFLINE_SCRIPTS
    procs = {n: subprocess.Popen([sys.executable, str(TOOLS / n), "--help"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, cwd=REPO) for n in names}
    for n, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, (n, err)
        assert "usage:" in out, n
        if n in GCS_SCRIPTS:
            # --url with PX4's ground-station default, as foldquad-gcs; the exit codes
            assert f"default {gcs.DEFAULT_URL}" in " ".join(out.split()), n
            assert "exit codes: 0 done; 1 the vehicle refused" in " ".join(out.split()), n
    # every script in tools/ is one of these (a new one must be added here and tested)
    assert sorted(p.name for p in TOOLS.glob("*.py")) == sorted(names)


@pytest.mark.parametrize("name, argv, says", [
    ("cycle_formations.py", ["--formations", "H", "Q"], "unknown formation 'Q'"),
    ("cycle_formations.py", ["--waypoints", "1,x"], "is not NORTH,EAST"),
    ("cycle_formations.py", ["--alt", "-1"], "must be > 0"),
    ("sweep_arm_angles.py", ["--angles", "45", "95"], "arm angle 95.0 deg is outside 0 .. 90 deg"),
    ("sweep_arm_angles.py", ["--arms", "5"], "invalid choice: 5"),
    ("sweep_arm_angles.py", ["--window", "nan"], "must be finite"),
    ("fly_mission.py", ["configs/missions/does_not_exist.plan"], "does_not_exist.plan"),
])
def test_bad_input_is_a_usage_error_before_any_flight(name, argv, says):
    # no vehicle is running on this port: each is refused before it connects
    r = tool(name, "--url", f"udpin:127.0.0.1:{free_udp_port()}", "--heartbeat-timeout", "0.5", *argv)
    assert r.returncode == gcs.EXIT_USAGE, (r.stdout, r.stderr)
    assert says in r.stderr, r.stderr


def test_lockstep_critical_path_refuses_a_flight_shorter_than_its_warm_up():
    r = tool("lockstep_critical_path.py", "--ticks", "200")
    assert r.returncode == 2 and "--ticks must exceed 200 (the warm-up), got 200" in r.stderr, r.stderr


def test_lockstep_critical_path_measures_both_turns():
    # 100 ticks after the warm-up: a few seconds; the figures are CPU times of this machine
    r = tool("lockstep_critical_path.py", "--ticks", "300")
    assert r.returncode == 0, r.stderr
    f = json.loads(r.stdout)
    # the controller's turn holds at least an attitude-MPC solve (> 10 us anywhere), the SITL's ten
    # physics steps; both sums are what they say to the printed rounding (0.1 us each)
    assert f["fc_pre"] > 10.0 and f["sitl_crit"] > 10.0 and f["fc_after"] > 0.0, f
    assert f["crit"] == pytest.approx(f["fc_pre"] + f["sitl_crit"], abs=0.15), f
    # what a pipelined tick overlaps (the ten physics steps, the next batch built) is inside the
    # SITL's turn, so the pipelined critical path is shorter but still holds the controller's turn
    assert 0.0 < f["sitl_ahead"] < f["sitl_crit"], f
    assert f["crit_pipelined"] == pytest.approx(f["crit"] - f["sitl_ahead"], abs=0.25), f
    assert f["fc_pre"] < f["crit_pipelined"] < f["crit"], f


def test_controller_parts_cpu_times_the_controllers_parts_per_tick():
    r = tool("controller_parts_cpu.py", "--duration-s", "2", "--json")
    assert r.returncode == 0, r.stderr
    f = json.loads(r.stdout)
    assert f["ticks"] == 200                     # 2 s at the 100 Hz tick
    parts = f["parts"]
    # the parts every configuration calls are there, with some CPU time each; the median x calls
    # figure cannot exceed the mean by more than the spread of one part's calls allows
    for name in ("fc.attitude_mpc", "fc.controller_other", "fc.failure_detector"):
        assert parts[name]["mean_us"] > 0.0 and parts[name]["bench_us"] > 0.0, (name, parts[name])
    assert "fc.hil_decode" not in parts          # the controller process's own parts are not in this loop
    r = tool("controller_parts_cpu.py", "--duration-s", "0")
    assert r.returncode == 2 and "--duration-s must be > 0, got 0.0" in r.stderr, r.stderr


@pytest.mark.mavlink
def test_lockstep_pipeline_ab_flies_plain_pipelined_and_in_process():
    r = tool("lockstep_pipeline_ab.py", "--duration-s", "2", "--rounds", "1", "--estimator", "truth", "--json")
    assert r.returncode == 0, r.stderr
    f = json.loads(r.stdout)
    # one flight of each (the tool itself checks the summary says pipelined or not), each a factor
    assert all(len(v) == 1 and v[0] > 0.0 for v in f["rtf"].values()), f
    med = f["median_rtf"]
    assert f["pipelined_over_plain"] == pytest.approx(med["pipelined"] / med["plain"], abs=1e-3)
    assert f["plain_over_in_process"] == pytest.approx(med["plain"] / med["in_process"], abs=1e-3)
    r = tool("lockstep_pipeline_ab.py", "--rounds", "0")
    assert r.returncode == 2 and "--rounds must be >= 1, got 0" in r.stderr, r.stderr


def test_tune_pid_refuses_a_figure_it_cannot_write_before_flying(tmp_path):
    r = tool("tune_pid.py", "--figure", str(tmp_path / "grid.txt"))
    assert r.returncode == 2 and "--figure" in r.stderr and ".png" in r.stderr, r.stderr


def test_no_vehicle_is_exit_3_and_a_busy_port_exit_4(tmp_path):
    port = free_udp_port()
    r = tool("cycle_formations.py", "--url", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "0.3")
    assert r.returncode == gcs.EXIT_NO_ANSWER and "cycle_formations: no heartbeat" in r.stderr, r.stderr
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        r = tool("fly_mission.py", "--url", f"udpin:127.0.0.1:{port}", "configs/missions/square_4m.txt")
    assert r.returncode == gcs.EXIT_LINK and "fly_mission: cannot open" in r.stderr, r.stderr


# ======================================================================================
# The offline tools
# ======================================================================================
def test_fit_airframe_reproduces_the_cad_table(tmp_path):
    out = tmp_path / "fitted.yaml"
    r = tool("fit_airframe.py", "--fix", "mass_arm_kg=0.02", "--out", str(out))
    assert r.returncode == 0, r.stderr
    # the README's figure: every diagonal entry within 1.0 % of the paper's CAD table
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("max |error|")][0]
    assert float(line.split()[2].rstrip("%")) < 1.0, line
    # the written airframe loads and keeps the total mass (1 kg; 1e-5: the YAML holds each
    # component mass to 6 decimals) with the fixed arm mass
    af = load_airframe(out)
    assert af.mass_kg == pytest.approx(1.0, abs=1e-5) and af.mass_arm_kg == 0.02
    r = tool("fit_airframe.py", "--fix", "mass_arm=0.02")
    assert r.returncode == gcs.EXIT_USAGE and "unknown parameter 'mass_arm'" in r.stderr


def test_identify_attitude_finds_the_tuned_model():
    from firmware_model.control.flight_controller import ControllerTuning
    r = tool("identify_attitude.py")
    assert r.returncode == 0, r.stderr
    got = {}
    for ln in r.stdout.splitlines():
        if ln.startswith(("roll:", "pitch:")):
            label, rest = ln.split(":", 1)
            f = rest.replace(",", " ").split()
            got[label] = (float(f[2]), float(f[6]))    # "tau = 0.1548 s, K = 1.0509 ..."
    pm = ControllerTuning.load().position
    # the tuning file holds what this tool identified (--write), to its 4 printed decimals
    assert got["roll"] == pytest.approx((pm.roll_time_constant_s, pm.roll_gain), abs=1e-4)
    assert got["pitch"] == pytest.approx((pm.pitch_time_constant_s, pm.pitch_gain), abs=1e-4)
    assert tool("identify_attitude.py", "--step-deg", "30").returncode == gcs.EXIT_USAGE


# ======================================================================================
# The ground-station scripts on the real vehicle
# ======================================================================================
#: Take off to 1 m, formation H, 1 m north (hold 1 s), land: ~15 s of simulation.
SHORT_MISSION = """QGC WPL 110
0\t1\t3\t22\t0\t0\t0\t0\t{home_lat:.7f}\t{home_lon:.7f}\t1\t1
1\t0\t2\t31010\t1\t0\t0\t0\t0\t0\t0\t1
2\t0\t3\t16\t1\t0\t0\tnan\t{lat:.7f}\t{lon:.7f}\t1\t1
3\t0\t3\t21\t0\t0\t0\tnan\t{lat:.7f}\t{lon:.7f}\t0\t1
"""


@pytest.mark.mavlink
def test_fly_mission_flies_a_file_to_the_landing(tmp_path):
    from foldquad.gcs.mission_files import load_mission_home, read_mission_file
    from foldquad_core.geo import global_to_ne, ne_to_global
    home = load_mission_home()
    lat, lon = ne_to_global(1.0, 0.0, home)
    plan = tmp_path / "short.txt"
    plan.write_text(SHORT_MISSION.format(home_lat=home.latitude_deg, home_lon=home.longitude_deg, lat=lat, lon=lon))
    items = read_mission_file(plan).items
    with running_vehicle(tmp_path) as v:
        code, out, err, seen = fly_tool(v, "fly_mission.py", str(plan))
        assert code == gcs.EXIT_OK, out + err
        assert f"upload: {len(items)} items: MAV_MISSION_ACCEPTED" in out
        assert f"mission complete: {len(items)} items reached, landed" in out, out
        # what the vehicle reported: every item reached once, in order
        assert v.observer.telemetry.reached == list(range(len(items)))
        assert v.observer.wait_landed(20.0)
        # landed 1 m north of home (0.15 m: 0.1 m acceptance radius plus the landing drift)
        n, e, d = v.observer.telemetry.position_ned_m
        wn, we = global_to_ne(lat, lon, home)
        assert math.hypot(n - wn, e - we) < 0.15 and abs(d) < 0.1, (n, e, d)
    # the formation item ran: the arms ended in H (1 deg: FRM_TOL)
    assert seen and close_to(seen[-1][2], FORMATIONS_DEG["H"]), seen[-1]


@pytest.mark.mavlink
def test_cycle_formations_changes_formation_at_each_waypoint(tmp_path):
    waypoints = [(1.0, 0.0), (1.0, 1.0)]
    with running_vehicle(tmp_path) as v:
        code, out, err, seen = fly_tool(v, "cycle_formations.py", "--alt", "1", "--waypoints",
                                        *(f"{n},{e}" for n, e in waypoints), "--formations", "H", "T")
        assert code == gcs.EXIT_OK, out + err
        lines = out.splitlines()
        # each waypoint reached where it is (0.15 m: the script's --radius), then its formation
        for i, ((n, e), name) in enumerate(zip(waypoints, ("H", "T"))):
            at = [ln for ln in lines if ln.startswith(f"waypoint {i} reached at NED")]
            assert len(at) == 1, out
            pn, pe, pd = (float(v) for v in at[0].split("(")[1].split(")")[0].split(","))
            assert math.hypot(pn - n, pe - e) <= 0.15 and abs(pd + 1.0) <= 0.15, at[0]
            done = [ln for ln in lines if ln.startswith(f"  formation {name}: MAV_RESULT_ACCEPTED")]
            assert len(done) == 1, out
            arms = [float(a) for a in done[0].split("arms ")[1].split(" deg")[0].split("/")]
            assert close_to(arms, FORMATIONS_DEG[name]), done[0]
            assert any(ln.startswith(f"  formation {name}: ") and ln.endswith(" %") for ln in lines), out
        assert lines[-1].startswith("landed at NED"), out
        n, e, d = v.observer.telemetry.position_ned_m
        assert math.hypot(n - 1.0, e - 1.0) < 0.15 and abs(d) < 0.1, (n, e, d)
    # the vehicle's own actuator reports: X at the start, then H, then T (each within 1 deg)
    order = []
    for _, _, arms in seen:
        name = next((f for f, ref in FORMATIONS_DEG.items() if close_to(arms, ref)), None)
        if name is not None and (not order or order[-1] != name):
            order.append(name)
    assert order == ["X", "H", "T"], order


@pytest.mark.mavlink
def test_sweep_arm_angles_records_the_hover_thrust_split(tmp_path):
    af = load_airframe()
    angles = (60.0, 20.0)              # rear arms 2, 3; arms 1, 4 stay at X's 45 deg
    out_csv = tmp_path / "sweep.csv"
    with running_vehicle(tmp_path, ["--mode", "lpv"]) as v:
        # --window 8 --rate 200: at --speed max the vehicle runs ~25x real time, so the tool's default
        # 2 s window at 50 Hz of wall time holds ~4 reports, too few to average the roll torque's
        # wander out (measured: the split missed its tolerances in 4 of 7 runs with default, 1 of 5 with
        # paper); 8 s of vehicle time at 200 Hz holds tens (9 / 9 runs with default passed)
        code, out, err, seen = fly_tool(v, "sweep_arm_angles.py", "--alt", "1", "--arms", "2", "3",
                                        "--angles", *(f"{a:g}" for a in angles), "--csv", str(out_csv),
                                        "--settle", "2", "--window", "8", "--rate", "200")
        assert code == gcs.EXIT_OK, out + err
        assert err.strip().splitlines()[-1] == "landed", err
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == len(angles)
    for row, a in zip(rows, angles):
        cmd = [float(row[f"arm{i}_cmd_deg"]) for i in range(1, 5)]
        arms = [float(row[f"arm{i}_deg"]) for i in range(1, 5)]
        thrusts = np.array([float(row[f"thrust{i}_n"]) for i in range(1, 5)])
        assert cmd == [45.0, a, a, 45.0]
        assert close_to(arms, cmd), row                       # within FRM_TOL (1 deg)
        assert int(row["samples"]) >= 10, row                 # a mean, not a few reports
        # the measured split is the hover split of the geometry at those angles (zero
        # torque about the moved CoG, sum = m g). The sweep moves each motor by 0.13..0.38 N
        # from X's 2.45 N. The noisy estimate makes the attitude MPC's roll torque wander
        # around zero, which moves thrust between the left and right motors of a pair (seen:
        # 0.08 N on a loaded machine, 0.02 N on a quiet one): each motor within 0.1 N, and
        # the front and rear pair sums (where roll cancels; set by the pitch balance about
        # the moved CoG) within 0.05 N
        expected = hover_thrusts_n(np.radians(arms), af)
        np.testing.assert_allclose(thrusts, expected, atol=0.1)
        np.testing.assert_allclose([thrusts[0] + thrusts[3], thrusts[1] + thrusts[2]],
                                   [expected[0] + expected[3], expected[1] + expected[2]], atol=0.05)
        assert float(row["thrust_total_n"]) == pytest.approx(af.hover_thrust_n, abs=0.05)
    # the split differs between the two points as the geometry says (motors 1/4 carry
    # more with the rear arms folded back, less with them swung sideways)
    t0 = [float(rows[0][f"thrust{i}_n"]) for i in (1, 2)]
    t1 = [float(rows[1][f"thrust{i}_n"]) for i in (1, 2)]
    assert t0[0] > t0[1] + 0.2 and t1[1] > t1[0] + 0.6, (t0, t1)
    # the arms went back to X before the landing (the vehicle's own report)
    assert seen and close_to(seen[-1][2], FORMATIONS_DEG["X"]), seen[-1]


@pytest.mark.mavlink
@pytest.mark.xdist_group("shared_vehicle")
def test_sweep_arm_angles_refuses_in_switching_mode_before_arming(shared_vehicle, tmp_path):
    v = shared_vehicle   # shared (tests/conftest.py): the refusal changes nothing
    code, out, err, _ = fly_tool(v, "sweep_arm_angles.py", "--csv", str(tmp_path / "s.csv"))
    assert code == gcs.EXIT_REJECTED, out + err
    # the vehicle's own reason is in the one-line error
    assert "arm angles (LPV check): MAV_RESULT_DENIED (arbitrary arm angles need the LPV" in err, err
    v.pump(0.5)
    assert not v.observer.telemetry.armed


def test_morph_torque_table_says_the_lag_impulse_is_the_ramps_own():
    """tools/morph_torque.py's table (docs/control.md, item 4): the motors' 25 ms lag leaves a
    torque out of a formation change's thrust redistribution whose impulse does not depend on the
    ramp (its peak does, about 1/ramp); Y -> T's is the largest."""
    r = tool("morph_torque.py", "--no-figure")
    assert r.returncode == 0, r.stderr
    rows = {}
    for line in r.stdout.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and "→" in cells[0]:
            peak_y = float(cells[2].split("/")[1])
            rows[(cells[0], float(cells[1]))] = (peak_y, float(cells[3]))
    ramps = (0.25, 0.5, 1.0, 3.0)
    assert {k[0] for k in rows} == {"X → H", "H → Y", "Y → T", "T → X"} and len(rows) == 16, rows
    # Y -> T: impulse -0.030 N m s at every ramp (within 1 mN m s: the servos' lag adds a little at 0.25 s)
    assert all(abs(rows[("Y → T", t)][1] + 0.030) <= 0.001 for t in ramps)
    # its peak 0.168 N m at 0.25 s (above the 0.1 N m limit), 0.048 at 1 s (above the square's 0.02)
    assert 0.16 <= rows[("Y → T", 0.25)][0] <= 0.18 and 0.045 <= rows[("Y → T", 1.0)][0] <= 0.051
    # peak x ramp roughly constant from 0.5 s on (the impulse spread over the ramp): within 10 %
    prod = [rows[("Y → T", t)][0] * t for t in (0.5, 1.0, 3.0)]
    assert max(prod) <= 1.1 * min(prod), prod
    # X -> H moves the arms symmetrically: no torque at all
    assert all(rows[("X → H", t)] == (0.0, 0.0) for t in ramps)
