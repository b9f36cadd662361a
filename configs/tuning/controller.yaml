# The controller that flies, and the presets of the MPC cascade. Read by
# firmware_model.control.controllers.load_controller_selection (docs/control.md).
#
# name: a controller of the registry (firmware_model/control/controllers.py):
#   paper   - the paper's switching MPC cascade exactly (the golden figures);
#   default - the same cascade with the parts of `presets.default` switched on (issue 16).
# --controller NAME on foldquad sim / foldquad run / foldquad-fc, the campaign factor
# `controller` and the MAVLink parameter FQ_CTRL (only while disarmed) override it.
controller:
  name: paper

# A preset is data: which parts of the one cascade are on, with which tuning (no fork of the
# code). `paper` is every part off. Each part is its own switch and MAVLink parameter.
presets:
  default: {}
