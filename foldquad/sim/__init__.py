"""The in-process closed loop (``foldquad sim``): plant + mixer + both MPCs, no MAVLink.
"""
