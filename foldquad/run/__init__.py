"""``foldquad run``: the two processes over MAVLink, supervised, with a ground-station step and
the merge of their logs.
"""
