"""Mission transfer for :class:`~foldquad.gcs.client.VehicleLink` (MAVSDK's MissionRaw plugin): upload,
download and clear, the ground-station side of the MAVLink mission protocol, with the items in
the wire format both ends share (:mod:`foldquad_core.mission_wire`). The vehicle drives an
upload; on silence the last message is repeated, then the transfer is cancelled.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from foldquad.gcs.protocol import EXIT_NO_ANSWER, EXIT_REJECTED, EXIT_USAGE, GcsError, mission_result_name
from foldquad.gcs.transport import Transport
from foldquad_core.mission_wire import MissionResult, RawMissionItem, item_int_message, raw_item_from_message


class MissionTransfer:
    """Mission upload, download and clear on a :class:`Transport`."""

    def __init__(self, link: Transport) -> None:
        self._link = link

    def _mission_ack_from_vehicle(self, m: Any, mission_type: int) -> bool:
        return m.get_type() == "MISSION_ACK" and int(getattr(m, "mission_type", 0) or 0) == mission_type

    def upload_mission(self, items: Sequence[RawMissionItem], *, mission_type: int = 0,
                       on_item: Callable[[int, int], None] | None = None) -> int:
        """Upload a mission (MISSION_COUNT → MISSION_REQUEST_INT … → MISSION_ACK).

        The vehicle drives the transfer; on ``timing.mission_timeout_s`` of silence the
        last message (COUNT or the last item sent) is repeated, up to
        ``timing.mission_retries`` times, then the upload is cancelled (MISSION_ACK
        OPERATION_CANCELLED) so that the vehicle keeps its previous mission.

        Returns
        -------
        int
            MAV_MISSION_RESULT of the vehicle's MISSION_ACK (0 = accepted).

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if the vehicle went silent.
        """
        n = len(items)
        for i, it in enumerate(items):
            if it.seq != i:
                raise GcsError(f"mission item {i} has seq {it.seq}", EXIT_USAGE)
        ts, tc = self._link.target_system, self._link.target_component
        last_sent = self._link.mav.mission_count_encode(ts, tc, n, mission_type)
        self._link.mav.send(last_sent)
        retries = 0

        def relevant(m: Any) -> bool:
            t = m.get_type()
            if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                return int(getattr(m, "mission_type", 0) or 0) == mission_type
            return self._mission_ack_from_vehicle(m, mission_type)

        while True:
            msg = self._link.wait_for(relevant, self._link.timing.mission_timeout_s)
            if msg is None:
                retries += 1
                if retries > self._link.timing.mission_retries:
                    self._link.mav.send(self._link.mav.mission_ack_encode(ts, tc, MissionResult.OPERATION_CANCELLED,
                                                              mission_type))
                    raise GcsError(f"mission upload: the vehicle stopped answering ({retries} x "
                                   f"{self._link.timing.mission_timeout_s:g} s); upload cancelled", EXIT_NO_ANSWER)
                self._link.mav.send(last_sent)
                continue
            retries = 0
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            seq = int(msg.seq)
            if not 0 <= seq < n:
                self._link.mav.send(self._link.mav.mission_ack_encode(ts, tc, MissionResult.INVALID_SEQUENCE, mission_type))
                raise GcsError(f"mission upload: the vehicle asked for item {seq} of {n}", EXIT_REJECTED)
            last_sent = item_int_message(self._link.mav, items[seq], ts, tc)
            self._link.mav.send(last_sent)
            if on_item is not None:
                on_item(seq, n)

    def download_mission(self, *, mission_type: int = 0) -> list[RawMissionItem]:
        """Download the vehicle's mission (REQUEST_LIST → COUNT, REQUEST_INT(seq) → ITEM…, ACK).

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` if COUNT or an item does not come after all retries,
            :data:`EXIT_REJECTED` if the vehicle answers with an error MISSION_ACK.
        """
        ts, tc = self._link.target_system, self._link.target_component

        def count_or_ack(m: Any) -> bool:
            # an ACCEPTED ACK is never the answer to REQUEST_LIST: it is the vehicle repeating the
            # ACK of an upload that just ended (it repeats it for a repeated last item), so only
            # an error ACK refuses the download
            return (m.get_type() == "MISSION_COUNT" and int(getattr(m, "mission_type", 0) or 0) == mission_type) \
                or (self._mission_ack_from_vehicle(m, mission_type) and int(m.type) != MissionResult.ACCEPTED)

        msg = None
        for _ in range(self._link.timing.mission_retries + 1):
            self._link.mav.send(self._link.mav.mission_request_list_encode(ts, tc, mission_type))
            msg = self._link.wait_for(count_or_ack, self._link.timing.mission_timeout_s)
            if msg is not None:
                break
        if msg is None:
            raise GcsError("mission download: no MISSION_COUNT from the vehicle", EXIT_NO_ANSWER)
        if msg.get_type() == "MISSION_ACK":
            raise GcsError(f"mission download: {mission_result_name(msg.type)}", EXIT_REJECTED)
        count = int(msg.count)
        items: list[RawMissionItem] = []
        for seq in range(count):
            item = None
            for _ in range(self._link.timing.mission_retries + 1):
                self._link.mav.send(self._link.mav.mission_request_int_encode(ts, tc, seq, mission_type))
                item = self._link.wait_for(lambda m: m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM")
                                     and int(m.seq) == seq, self._link.timing.mission_item_timeout_s)
                if item is not None:
                    break
            if item is None:
                self._link.mav.send(self._link.mav.mission_ack_encode(ts, tc, MissionResult.OPERATION_CANCELLED, mission_type))
                raise GcsError(f"mission download: item {seq} of {count} did not come", EXIT_NO_ANSWER)
            items.append(raw_item_from_message(item))
        self._link.mav.send(self._link.mav.mission_ack_encode(ts, tc, MissionResult.ACCEPTED, mission_type))
        return items

    def clear_mission(self, *, mission_type: int = 0) -> int:
        """MISSION_CLEAR_ALL; returns the MAV_MISSION_RESULT of the vehicle's ACK.

        Raises
        ------
        GcsError
            :data:`EXIT_NO_ANSWER` without an ACK after all retries.
        """
        ts, tc = self._link.target_system, self._link.target_component
        for _ in range(self._link.timing.mission_retries + 1):
            self._link.mav.send(self._link.mav.mission_clear_all_encode(ts, tc, mission_type))
            ack = self._link.wait_for(lambda m: self._mission_ack_from_vehicle(m, mission_type),
                                self._link.timing.mission_timeout_s)
            if ack is not None:
                return int(ack.type)
        raise GcsError("mission clear: no MISSION_ACK from the vehicle", EXIT_NO_ANSWER)


__all__ = ["MissionTransfer"]
