"""The EKF's settings: noises, gates, delays and checks, one tunable declaration each.

Names follow PX4's EKF2 (``src/modules/ekf2/params_*.yaml``) where the meaning matches
(``EKF2_GYR_NOISE`` …); the few without an EKF2 counterpart carry ``FQ_`` names.
PX4's defaults are quoted in each description where ours differ: EKF2's IMU noises
are sized for a vibrating airframe, the SITL's sensors are those of ``configs/sitl.yaml``.
Loaded from ``configs/tuning/estimator.yaml`` (:func:`load_ekf_params`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from foldquad_core.config import load_yaml, resolve_config
from foldquad_core.tunables import Param, read_section, tunable, validate

#: The aiding sources the EKF can fuse besides the IMU.
SENSORS = ("mocap", "gps", "baro", "mag")


@dataclass(frozen=True)
class EkfParams:
    """Error-state EKF settings (SI units in the field names; see docs/estimation.md)."""

    # -- IMU prediction ----------------------------------------------------------
    gyro_noise_rad_s: float = tunable(0.004, unit="rad/s", min=1e-4, max=0.1, param="EKF2_GYR_NOISE",
                                      description="rate gyro noise for covariance prediction (PX4 0.015)")
    accel_noise_m_s2: float = tunable(0.35, unit="m/s^2", min=0.001, max=1.0, param="EKF2_ACC_NOISE",
                                      description="accelerometer noise for covariance prediction (PX4 0.35)")
    accel_noise_arms_moving_m_s2: float = tunable(
        1.0, unit="m/s^2", min=0.001, max=10.0, param="FQ_ACC_NOISE_ARM",
        description="accelerometer noise while the arms move: the lever-arm terms of the servos' own dynamics "
                    "that a 100 Hz sample aliases")
    gyro_bias_noise_rad_s2: float = tunable(1e-4, unit="rad/s^2", min=0.0, max=0.01, param="EKF2_GYR_B_NOISE",
                                            description="process noise of the gyro bias (PX4 0.001)")
    accel_bias_noise_m_s3: float = tunable(1e-3, unit="m/s^3", min=0.0, max=0.01, param="EKF2_ACC_B_NOISE",
                                           description="process noise of the accelerometer bias (PX4 0.003)")
    gyro_bias_init_rad_s: float = tunable(0.01, unit="rad/s", min=0.0, max=0.2, param="EKF2_GBIAS_INIT",
                                          description="1-sigma gyro switch-on bias (PX4 0.1)")
    accel_bias_init_m_s2: float = tunable(0.2, unit="m/s^2", min=0.0, max=0.5, param="EKF2_ABIAS_INIT",
                                          description="1-sigma accelerometer switch-on bias (PX4 0.2)")
    angle_err_init_rad: float = tunable(0.1, unit="rad", min=0.0, max=0.5, param="EKF2_ANGERR_INIT",
                                        description="1-sigma tilt uncertainty at start (PX4 0.1)")
    gyro_bias_limit_rad_s: float = tunable(0.15, unit="rad/s", min=0.0, max=0.4, param="EKF2_GYR_B_LIM",
                                           description="gyro bias learning limit (PX4 0.15)")
    accel_bias_limit_m_s2: float = tunable(0.4, unit="m/s^2", min=0.0, max=0.8, param="EKF2_ABL_LIM",
                                           description="accelerometer bias learning limit (PX4 0.4)")
    imu_position_m: tuple = tunable(
        (0.0, 0.0, 0.0), unit="m", min=-1.0, max=1.0, length=3,
        param=(Param("EKF2_IMU_POS_X", (0,), "m", "IMU position forward of the geometric centre"),
               Param("EKF2_IMU_POS_Y", (1,), "m", "IMU position right of the geometric centre"),
               Param("EKF2_IMU_POS_Z", (2,), "m", "IMU position below the geometric centre")),
        description="IMU position in the body (FRD) from the geometric centre")
    # -- fusion horizon and output predictor -------------------------------------
    delay_max_ms: float = tunable(200.0, unit="ms", min=0.0, max=1000.0, param="EKF2_DELAY_MAX",
                                  description="longest fusion horizon; the filter runs the largest delay of the "
                                              "sensors it fuses behind, at most this (PX4 200)")
    tau_vel_s: float = tunable(0.05, unit="s", min=0.01, max=1.0, param="EKF2_TAU_VEL",
                               description="output predictor velocity time constant (PX4 0.25; 0.05 tracks "
                                           "100 Hz motion capture to 0.2 mm)")
    tau_pos_s: float = tunable(0.1, unit="s", min=0.1, max=1.0, param="EKF2_TAU_POS",
                               description="output predictor position time constant (PX4 0.25)")
    # -- motion capture (external vision) ----------------------------------------
    ev_delay_ms: float = tunable(10.0, unit="ms", min=0.0, max=300.0, param="EKF2_EV_DELAY",
                                 description="motion capture delay (PX4 0)")
    ev_pos_noise_m: float = tunable(0.003, unit="m", min=0.0005, max=1.0, param="EKF2_EVP_NOISE",
                                    description="motion capture position noise (PX4 0.1, min 0.01)")
    ev_att_noise_rad: float = tunable(0.002, unit="rad", min=0.0005, max=1.0, param="EKF2_EVA_NOISE",
                                      description="motion capture angle noise (PX4 0.1, min 0.05)")
    ev_pos_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="EKF2_EVP_GATE",
                                    description="motion capture position innovation gate (PX4 5)")
    ev_att_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="FQ_EVA_GATE",
                                    description="motion capture angle innovation gate")
    # -- GNSS ---------------------------------------------------------------------
    gps_delay_ms: float = tunable(110.0, unit="ms", min=0.0, max=300.0, param="EKF2_GPS_DELAY",
                                  description="GNSS delay (PX4 110)")
    gps_pos_noise_m: float = tunable(0.5, unit="m", min=0.01, max=10.0, param="EKF2_GPS_P_NOISE",
                                     description="GNSS position noise (PX4 0.5)")
    gps_vel_noise_m_s: float = tunable(0.3, unit="m/s", min=0.01, max=5.0, param="EKF2_GPS_V_NOISE",
                                       description="GNSS velocity noise (PX4 0.3)")
    gps_pos_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="EKF2_GPS_P_GATE",
                                     description="GNSS position innovation gate (PX4 5)")
    gps_vel_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="EKF2_GPS_V_GATE",
                                     description="GNSS velocity innovation gate (PX4 5)")
    # GPS checks before the origin is set (gps_origin.py; EKF2_GPS_CHECK's fix, satellite and accuracy bits)
    gps_req_eph_m: float = tunable(3.0, unit="m", min=2.0, max=100.0, param="EKF2_REQ_EPH",
                                   description="largest receiver-reported horizontal accuracy to set the origin "
                                               "(PX4 3)")
    gps_req_epv_m: float = tunable(5.0, unit="m", min=2.0, max=100.0, param="EKF2_REQ_EPV",
                                   description="largest receiver-reported vertical accuracy to set the origin (PX4 5)")
    gps_req_nsats: int = tunable(6, unit="", min=4, max=12, param="EKF2_REQ_NSATS",
                                 description="fewest satellites to set the origin (PX4 6)")
    gps_req_health_s: float = tunable(10.0, unit="s", min=0.0, max=100.0, param="EKF2_REQ_GPS_H",
                                      description="the checks must pass this long before the origin is set (PX4 10; "
                                                  "PX4's SITL start-up sets 0.5)")
    # -- barometer ----------------------------------------------------------------
    baro_delay_ms: float = tunable(0.0, unit="ms", min=0.0, max=300.0, param="EKF2_BARO_DELAY",
                                   description="barometer delay (PX4 0)")
    baro_noise_m: float = tunable(0.5, unit="m", min=0.01, max=15.0, param="EKF2_BARO_NOISE",
                                  description="barometric altitude noise (PX4 3.5)")
    baro_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="EKF2_BARO_GATE",
                                  description="barometer innovation gate (PX4 5)")
    baro_rate_hz: float = tunable(20.0, unit="Hz", min=1.0, max=200.0, param="EKF2_BARO_RATE",
                                  description="largest barometer fusion rate (PX4 20)")
    baro_offset_tau_s: float = tunable(20.0, unit="s", min=0.1, max=1000.0, param="FQ_BARO_OFS_TAU",
                                       description="time constant of the baro offset learned against the height "
                                                   "reference")
    # -- magnetometer -------------------------------------------------------------
    mag_delay_ms: float = tunable(0.0, unit="ms", min=0.0, max=300.0, param="EKF2_MAG_DELAY",
                                  description="magnetometer delay (PX4 0)")
    mag_noise_gauss: float = tunable(0.02, unit="gauss", min=0.001, max=1.0, param="EKF2_MAG_NOISE",
                                     description="magnetometer 3-axis noise (PX4 0.05)")
    mag_gate_sd: float = tunable(5.0, unit="SD", min=1.0, max=100.0, param="EKF2_MAG_GATE",
                                 description="magnetometer innovation gate (PX4 3)")
    mag_rate_hz: float = tunable(15.0, unit="Hz", min=1.0, max=200.0, param="EKF2_MAG_RATE",
                                 description="largest magnetometer fusion rate (PX4 15)")
    earth_field_ned_gauss: tuple = tunable((0.2131, 0.0112, 0.4299), unit="gauss", min=-2.0, max=2.0, length=3,
                                           description="the earth's field at home, NED (WMM; configs/sitl.yaml)")
    # -- health -------------------------------------------------------------------
    fault_time_s: float = tunable(1.0, unit="s", min=0.05, max=30.0, param="FQ_EKF_FAULT_T",
                                  description="a sensor failing its checks this long is no longer trusted")
    recover_time_s: float = tunable(5.0, unit="s", min=0.1, max=600.0, param="FQ_EKF_RECOV_T",
                                    description="a distrusted sensor passing its checks this long is trusted again")
    gyro_max_rad_s: float = tunable(20.0, unit="rad/s", min=1.0, max=100.0,
                                    description="a gyro sample above this rate is refused (out of range)")
    accel_max_m_s2: float = tunable(80.0, unit="m/s^2", min=10.0, max=500.0,
                                    description="an accelerometer sample above this is refused (out of range)")
    imu_check_gate_sd: float = tunable(6.0, unit="SD", min=1.0, max=100.0, param="FQ_EKF_IMU_GATE",
                                       description="gate of the gyro/accelerometer checks against the aiding "
                                                   "sensors")
    imu_check_window_s: float = tunable(0.5, unit="s", min=0.05, max=10.0,
                                        description="window of the gyro/accelerometer checks")
    # -- arming: the filter converged (motion capture; PX4 does not arm before its EKF has) ------------
    arm_att_sd_rad: float = tunable(
        0.0005, unit="rad", min=0.0, max=0.5, param="FQ_ARM_ATT_SD",
        description="with motion capture, not armable until the filter's roll, pitch and yaw standard "
                    "deviations are below this (0: no check; the first pose alone leaves the sensor's 0.1 deg)")
    arm_vel_sd_m_s: float = tunable(
        0.005, unit="m/s", min=0.0, max=5.0, param="FQ_ARM_VEL_SD",
        description="with motion capture, not armable until the filter's velocity standard deviation is "
                    "below this (0: no check)")
    # -- the gyro's fallback (motion capture only) --------------------------------
    gyro_fallback: int = tunable(1, unit="", min=0, max=1, param="FQ_GYR_FB",
                                 description="1: with motion capture, a suspect or distrusted gyro is replaced by "
                                             "rates from the motion-capture attitudes (0: off)")
    gyro_fallback_accel_noise_rad_s2: float = tunable(
        1.0, unit="rad/s^2", min=0.01, max=100.0, param="FQ_GYR_FB_ACC",
        description="angular acceleration the fallback's torque model leaves out (white); sets its gains")

    # -- the gyro against the motor torques (without motion capture) -------------
    gyro_torque_gate_rad_s2: float = tunable(
        5.0, unit="rad/s^2", min=0.0, max=100.0, param="FQ_GYR_TQ_GATE",
        description="without motion capture, the gyro is distrusted when its roll/pitch angular acceleration "
                    "departs from the motor torques' by more than this (window mean, bias removed; 0: off)")
    gyro_torque_window_s: float = tunable(
        0.05, unit="s", min=0.02, max=0.5, param="FQ_GYR_TQ_WIN",
        description="window of the gyro/torque check's mean (read when the EKF is built)")
    gyro_torque_trigger_s: float = tunable(
        0.02, unit="s", min=0.0, max=1.0, param="FQ_GYR_TQ_TTRI",
        description="time beyond FQ_GYR_TQ_GATE before the gyro is distrusted")
    gyro_torque_bias_tau_s: float = tunable(
        1.0, unit="s", min=0.1, max=30.0, param="FQ_GYR_TQ_TAU",
        description="time constant of the gyro/torque residual's bias (CoG error, drag); the check judges "
                    "after 3x this of flight (read when the EKF is built)")

    def __post_init__(self) -> None:
        validate(self)

    def delay_ms(self, sensor: str) -> float:
        """The configured delay of one of :data:`SENSORS`, ms."""
        return {"mocap": self.ev_delay_ms, "gps": self.gps_delay_ms, "baro": self.baro_delay_ms,
                "mag": self.mag_delay_ms}[sensor]


def load_ekf_params(name_or_path: str | Path = "estimator") -> EkfParams:
    """Read ``configs/tuning/<name>.yaml`` (its ``ekf`` section); ConfigError names file, key, value."""
    root = load_yaml(resolve_config(name_or_path, "tuning"))
    root.check_known(("ekf",))
    sec = root.section("ekf")
    return EkfParams(**read_section(EkfParams, sec))


__all__ = ["EkfParams", "SENSORS", "load_ekf_params"]
