"""SITL process: nonlinear plant, motors, arm servos, mixer, sensors and its MAVLink link."""
