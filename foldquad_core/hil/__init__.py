"""The HIL link between the SITL and the controller: message codec, MAVLink framing and
transport, link configuration, ports and exit codes.
"""
