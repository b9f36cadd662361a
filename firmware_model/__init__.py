"""Controller process: attitude and position MPCs, mission logic, modes and MAVLink links."""
