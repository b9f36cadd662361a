"""MAVSDK-Python 4.1.0's Failure plugin, unchanged, on the running vehicle (mark ``clients``).

The MAVSDK script (a subprocess, as in tests/test_clients.py) checks ``health_all_ok()``,
finds injection refused while SYS_FAILURE_EN = 0 (MAVSDK reads the parameter and answers
DISABLED), sets it with the Param plugin (INT32 bytewise, as PX4), takes off, and injects ``SYSTEM_SERVO STUCK`` on arm 2; the test (the
observer, pymavlink) then asks for formation T and sees it FAIL naming arm 2 while the
vehicle hovers on. On the test's go, the script injects ``SYSTEM_MOTOR OFF`` on motor 1
and waits for MAVSDK's own telemetry to show the vehicle disarmed (flight termination).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
import time

import pytest

from foldquad_core.mavlink2 import mavlink2 as mav

from test_clients import vehicle  # noqa: F401  (fixture: real vehicle + observer on a free port)

pytestmark = [pytest.mark.clients, pytest.mark.mavlink]

SCRIPT = textwrap.dedent('''
    import json, sys, time
    from mavsdk import Mavsdk, Configuration, ComponentType
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.failure import Failure, FailureUnit, FailureType, FailureError
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    out = {}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(sys.argv[1])
    system = m.first_autopilot(30.0)
    tel, action, param = Telemetry(system), Action(system), Param(system)
    failure = Failure(system)   # reads SYS_FAILURE_EN (INT32, bytewise) when it is created
    t0 = time.monotonic()
    while not tel.health_all_ok():
        assert time.monotonic() - t0 < 30, "health never ok"
        time.sleep(0.05)
    try:
        failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
        out["gate"] = "SUCCESS"
    except FailureError as e:
        out["gate"] = e.result.name
    param.set_param_int("SYS_FAILURE_EN", 1)   # INT32, bytewise as PX4's
    out["sys_failure_en"] = param.get_param_int("SYS_FAILURE_EN")
    failure = Failure(system)   # a plugin created now reads the new value
    action.set_takeoff_altitude(2.0)
    action.arm()
    action.takeoff()
    t0 = time.monotonic()
    while tel.position().relative_altitude_m < 1.9:
        assert time.monotonic() - t0 < 60, "no take-off"
        time.sleep(0.05)
    time.sleep(1.0)
    failure.inject(FailureUnit.SYSTEM_SERVO, FailureType.STUCK, 2)
    print("SERVO_STUCK", flush=True)
    sys.stdin.readline()                       # the test flew its formation change
    failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    t_inj = time.monotonic()
    while tel.armed() and time.monotonic() - t_inj < 20:
        time.sleep(0.02)
    out["armed_after_motor_off"] = bool(tel.armed())
    out["disarm_wall_s"] = round(time.monotonic() - t_inj, 3)
    print("RESULT " + json.dumps(out), flush=True)
''')


def _texts(v) -> list[str]:
    return [t for _, t in v.observer.telemetry.statustexts]


def _wait_text(v, pattern: str, timeout_s: float = 20.0) -> re.Match:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for t in _texts(v):
            m = re.search(pattern, t)
            if m:
                return m
        v.observer.recv(0.1)
    pytest.fail(f"no STATUSTEXT matching {pattern!r}; got {_texts(v)[-15:]}")


def test_mavsdk_failure_plugin_stuck_servo_then_motor_off(vehicle, tmp_path):
    v = vehicle
    script = tmp_path / "mavsdk_failure.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, str(script), f"udpin://127.0.0.1:{v.api_remote_port}"],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        seen: list[str] = []

        def wait_line(marker: str) -> None:
            line = ""
            t0 = time.monotonic()
            while marker not in line:
                line = p.stdout.readline()
                seen.append(line)
                assert line or p.poll() is None, "the MAVSDK script ended early:\n" + "".join(seen)[-3000:]
                assert time.monotonic() - t0 < 150, f"the MAVSDK script never printed {marker}"

        wait_line("SERVO_STUCK")
        # the vehicle saw MAVSDK's command as a fault line
        _wait_text(v, r"fault: servo 2 stuck at t=")
        r = v.observer.command(31010, [3], final_timeout_s=20.0)   # T: 0/90/90/0
        assert r.result == mav.MAV_RESULT_FAILED
        _wait_text(v, r"formation T failed: arm 2 at 45\.0 deg")
        v.pump(2.0)
        tel = v.observer.telemetry
        assert [round(math.degrees(a), 1) for a in tel.arm_angles_rad] == [0.0, 45.0, 90.0, 0.0]
        n, e, d = tel.position_ned_m
        assert math.hypot(n, e) < 0.05 and d == pytest.approx(-2.0, abs=0.05)   # still hovering
        p.stdin.write("go\n")
        p.stdin.flush()
        text = p.communicate(timeout=60)[0]
    finally:
        if p.poll() is None:
            p.kill()
    lines = [ln for ln in text.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, text[-3000:]
    res = json.loads(lines[-1][len("RESULT "):])
    # the gate: with SYS_FAILURE_EN = 0 MAVSDK itself refuses (DISABLED: it read the
    # parameter from the vehicle, bytewise); the vehicle's own DENIED is tested with pymavlink
    assert res["gate"] == "DISABLED" and res["sys_failure_en"] == 1
    inj = _wait_text(v, r"fault: motor 1 off at t=([0-9.]+) s")
    det = _wait_text(v, r"motor 1 failure detected: .* at t=([0-9.]+) s")
    assert 0.0 < float(det.group(1)) - float(inj.group(1)) <= 0.5
    # flight termination, seen by MAVSDK's own telemetry
    assert res["armed_after_motor_off"] is False
