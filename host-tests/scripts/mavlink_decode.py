"""Decode a GPS_INPUT recording with pymavlink, an independent MAVLink implementation, and
check it against the values the flight should have sent.

    python host-tests/scripts/mavlink_decode.py RECORDING EXPECTED.csv

Every frame must pass pymavlink's MAVLink 2 checks (CRC with GPS_INPUT's CRC_EXTRA, length),
sequence numbers must count 0, 1, 2, ... (mod 256) from one sender, nothing may be left
over, and each frame's fields must equal EXPECTED.csv's row (columns: time_usec, fix_type,
lat, lon, vn, ve, horiz_accuracy, ignore_flags, system_id, component_id). Exit status 0
and "ok: N frames" on success; a message and status 1 otherwise.
"""

from __future__ import annotations

import csv
import math
import sys

from pymavlink.dialects.v20 import common as mavlink2

INTS = ("time_usec", "fix_type", "lat", "lon", "ignore_flags")
FLOATS = ("vn", "ve", "horiz_accuracy")


def check(recording: str, expected: str) -> int:
    data = open(recording, "rb").read()
    rows = list(csv.DictReader(open(expected, newline="")))
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = False  # a bad CRC or length raises instead of being skipped
    messages = mav.parse_buffer(data) or []
    if mav.buf_len() != 0:
        raise ValueError(f"{mav.buf_len()} bytes left over after the last frame")
    if len(messages) != len(rows):
        raise ValueError(f"{len(messages)} frames decoded, {len(rows)} expected")
    for i, (m, row) in enumerate(zip(messages, rows)):
        if m.get_type() != "GPS_INPUT" or m.get_msgId() != 232:
            raise ValueError(f"frame {i}: {m.get_type()} ({m.get_msgId()}), not GPS_INPUT")
        header = m.get_header()
        if header.seq != i % 256:
            raise ValueError(f"frame {i}: sequence {header.seq}, expected {i % 256}")
        if (header.srcSystem, header.srcComponent) != (int(row["system_id"]), int(row["component_id"])):
            raise ValueError(f"frame {i}: sender {header.srcSystem}/{header.srcComponent}")
        for k in INTS:
            if getattr(m, k) != int(row[k]):
                raise ValueError(f"frame {i}: {k} = {getattr(m, k)}, expected {row[k]}")
        for k in FLOATS:
            if not math.isclose(getattr(m, k), float(row[k]), rel_tol=1e-6, abs_tol=1e-6):
                raise ValueError(f"frame {i}: {k} = {getattr(m, k)}, expected {row[k]}")
    fixes = sum(m.fix_type == 3 for m in messages)
    print(f"ok: {len(messages)} frames ({fixes} with a 3-D fix), CRC_EXTRA "
          f"{mavlink2.MAVLink_gps_input_message.crc_extra}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(check(sys.argv[1], sys.argv[2]))
    except (ValueError, mavlink2.MAVError) as e:
        print(f"mavlink_decode: {e}", file=sys.stderr)
        sys.exit(1)
