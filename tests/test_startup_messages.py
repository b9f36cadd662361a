"""The start-up lines of foldquad-sitl and foldquad-fc are plain sentences, as PX4 prints its
own ("... on udp port 18570 remote port 14550"), not Python reprs."""

from __future__ import annotations

import re

from foldquad_sitl.sitl_process import listening_sentence


def test_sitl_says_where_it_waits_how_long_it_flies_and_its_tick():
    s = listening_sentence("127.0.0.1", 4567, None, 10_000, False)
    assert s == ("waiting for the controller on TCP 127.0.0.1:4567; the simulation runs until stopped "
                 "in ticks of 10 ms, in lockstep with the controller")
    s = listening_sentence("127.0.0.1", 4560, 6500, 10_000, True)
    assert "runs for 6500 ticks (65 s) in ticks of 10 ms, paced by the wall clock" in s


def test_fc_prints_one_sentence_per_ground_station_link():
    from test_gcs_link import Harness
    hh = Harness()
    try:
        lines = hh.link.port_sentences()
        ports = hh.link.local_ports
        assert len(lines) == len(ports) == 2
        for line, (name, port) in zip(lines, ports.items()):
            m = re.fullmatch(r"ground-station link (\w+) on UDP port (\d+), remote port (\d+) "
                             r"\(MAVLink 2, system id 1\)", line)
            assert m is not None, line
            assert m.group(1) == name and int(m.group(2)) == port
        assert not any(c in "".join(lines) for c in "{}'")       # no dict repr left
    finally:
        hh.close()
