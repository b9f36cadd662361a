"""Mission logic of the vehicle: mission items, the executor, the commander (modes, arming,
commands), mission settings and the scenario driver.
"""
