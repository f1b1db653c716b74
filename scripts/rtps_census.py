#!/usr/bin/env python3
"""Counts the RTPS datagrams on loopback by what they carry, for `scripts/lockstep-packets`.

Run inside the graph's network namespace (it needs root there: an AF_PACKET socket on `lo`).
It reads every IPv4/UDP packet that arrives on `lo` until SIGTERM or SIGINT, parses the RTPS
header and submessages (RTPS 2.5 9.4), and prints one JSON object:

  datagrams            every RTPS datagram seen
  by_kind              datagrams per kind, a kind being the datagram's submessages in order
                       (INFO_TS / INFO_DST / PAD left out), each tagged `user` or `builtin` by
                       its writer's (DATA, HEARTBEAT, GAP) or reader's (ACKNACK) entity kind,
                       `HBF` a HEARTBEAT with the final flag set; `mc:` marks multicast
  user_data_datagrams  datagrams with at least one user DATA submessage
  non_rtps             UDP datagrams that are not RTPS

Loopback shows each packet twice (outgoing and incoming); only the incoming copy is counted.
"""

import json
import signal
import socket
import struct
import sys
from collections import Counter

ETH_P_ALL = 3
SUBMESSAGES = {
    0x01: "PAD", 0x06: "ACKNACK", 0x07: "HB", 0x08: "GAP", 0x09: "INFO_TS", 0x0C: "INFO_SRC",
    0x0E: "INFO_DST", 0x12: "NACK_FRAG", 0x13: "HB_FRAG", 0x15: "DATA", 0x16: "DATA_FRAG",
}
SKIPPED = {"INFO_TS", "INFO_DST", "PAD"}
# Offset of the entity id that says whose submessage it is, from the submessage start:
# readerId then writerId follow the 4-byte header (DATA has 4 more bytes of flags/offset first).
ENTITY_OFFSET = {"DATA": 12, "HB": 8, "GAP": 8, "ACKNACK": 4}


def submessage_kinds(payload):
    """The kinds of the submessages of one RTPS datagram, in order."""
    kinds, off = [], 20  # the RTPS header is 20 bytes
    while off + 4 <= len(payload):
        sid, flags = payload[off], payload[off + 1]
        (length,) = struct.unpack("<H" if flags & 1 else ">H", payload[off + 2:off + 4])
        kind = SUBMESSAGES.get(sid, hex(sid))
        if kind == "HB" and flags & 2:
            kind = "HBF"
        ent = ENTITY_OFFSET.get("HB" if kind == "HBF" else kind)
        if ent is not None and off + ent + 4 <= len(payload):
            # Built-in entities have the two top bits of the entity kind set (RTPS 9.3.1.2).
            builtin = payload[off + ent + 3] & 0xC0 == 0xC0
            kind += ":builtin" if builtin else ":user"
        if kind not in SKIPPED:
            kinds.append(kind)
        if length == 0:  # "the submessage extends to the end of the message"
            break
        off += 4 + length
    return kinds


def main():
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.ntohs(ETH_P_ALL))
    sock.bind(("lo", 0))
    sock.settimeout(0.2)
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    by_kind, non_rtps, user_data = Counter(), 0, 0
    print("rtps_census: listening on lo", file=sys.stderr, flush=True)
    while not stop:
        try:
            pkt, addr = sock.recvfrom(65535)
        except (socket.timeout, InterruptedError):
            continue
        if addr[2] == socket.PACKET_OUTGOING or len(pkt) < 14 + 20 + 8:
            continue
        ip = pkt[14:]
        if ip[0] >> 4 != 4 or ip[9] != 17:  # IPv4, UDP
            continue
        payload = ip[(ip[0] & 15) * 4 + 8:]
        if payload[:4] != b"RTPS":
            non_rtps += 1
            continue
        kinds = submessage_kinds(payload)
        multicast = 224 <= ip[16] <= 239
        by_kind[("mc:" if multicast else "") + "+".join(kinds)] += 1
        user_data += "DATA:user" in kinds
    print(json.dumps({
        "datagrams": sum(by_kind.values()),
        "user_data_datagrams": user_data,
        "non_rtps": non_rtps,
        "by_kind": dict(by_kind.most_common()),
    }))


if __name__ == "__main__":
    main()
