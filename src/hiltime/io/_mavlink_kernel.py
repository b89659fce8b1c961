"""numba kernels of :mod:`hiltime.io.mavlink`: the frame walk and the CRC check.

The walk over a byte region is sequential (each header's length says where the next
frame starts); it runs twice, count then fill, so no over-sized arrays are allocated.
It follows pymavlink's parser (``robust_parsing``) byte for byte: a byte that is not a
start marker is garbage; a frame whose header is complete is consumed whole, whatever
its CRC says, so a bad frame never shifts the reading of the next one; a frame cut by
the end of its region is garbage.  ``cache=True`` keeps the compiled code between runs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._mavlink_wire import (
    BAD_CRC,
    BAD_FLAGS,
    HEADER_V1,
    HEADER_V2,
    IFLAG_SIGNED,
    OK,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    UNKNOWN_MSGID,
)


@njit(cache=True)
def walk(buf, starts, lengths, fill, crc_extra, known,
         f_region, f_off, f_ver, f_len, f_seq, f_sys, f_comp, f_msgid, f_status, f_signed,
         counts):  # pragma: no cover - compiled
    """Walk every region; fill the frame arrays when ``fill``.

    ``counts`` (int64[2]) receives the garbage bytes and the frames cut by a region's end.
    Returns the number of frames.
    """
    n = 0
    garbage = 0
    cut = 0
    for r in range(starts.shape[0]):
        i = starts[r]
        end = i + lengths[r]
        while i < end:
            b = buf[i]
            if b == STX_V1:
                hl = HEADER_V1
            elif b == STX_V2:
                hl = HEADER_V2
            else:
                garbage += 1
                i += 1
                continue
            if i + 3 > end:
                cut += 1
                garbage += end - i
                break
            plen = np.int64(buf[i + 1])
            total = hl + plen + 2
            signed = b == STX_V2 and (buf[i + 2] & IFLAG_SIGNED) != 0
            if signed:
                total += SIGNATURE_LEN
            if i + total > end:
                cut += 1
                garbage += end - i
                break
            if fill:
                f_region[n] = r
                f_off[n] = i
                f_len[n] = plen
                f_signed[n] = signed
                if hl == HEADER_V1:
                    f_ver[n] = 1
                    f_seq[n] = buf[i + 2]
                    f_sys[n] = buf[i + 3]
                    f_comp[n] = buf[i + 4]
                    msgid = np.int64(buf[i + 5])
                    flags_ok = True
                else:
                    f_ver[n] = 2
                    f_seq[n] = buf[i + 4]
                    f_sys[n] = buf[i + 5]
                    f_comp[n] = buf[i + 6]
                    msgid = (np.int64(buf[i + 7]) | (np.int64(buf[i + 8]) << 8)
                             | (np.int64(buf[i + 9]) << 16))
                    flags_ok = (buf[i + 2] & ~IFLAG_SIGNED) == 0
                f_msgid[n] = msgid
                if not flags_ok:
                    f_status[n] = BAD_FLAGS
                elif msgid >= known.shape[0] or not known[msgid]:
                    f_status[n] = UNKNOWN_MSGID
                else:
                    crc = np.int64(0xFFFF)
                    for k in range(i + 1, i + hl + plen):
                        t = (np.int64(buf[k]) ^ crc) & 0xFF
                        t = (t ^ (t << 4)) & 0xFF
                        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
                    t = (np.int64(crc_extra[msgid]) ^ crc) & 0xFF
                    t = (t ^ (t << 4)) & 0xFF
                    crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
                    c = i + hl + plen
                    got = np.int64(buf[c]) | (np.int64(buf[c + 1]) << 8)
                    f_status[n] = OK if got == crc else BAD_CRC
            n += 1
            i += total
    counts[0] = garbage
    counts[1] = cut
    return n
