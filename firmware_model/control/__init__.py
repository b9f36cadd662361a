"""The control cascade: both MPCs and their QP backends, the reference generator and smoother,
the formation manager (:mod:`firmware_model.control.flight_controller`).
"""
