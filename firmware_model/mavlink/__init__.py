"""MAVLink adapters of the controller process (the only modules here that import pymavlink).

Each module is a socket-free state machine: it takes received pymavlink messages and
the current wall time, and returns the messages to send. The process edge owns the
connection and the clock.
"""
