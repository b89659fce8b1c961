"""``hiltime capinfo``: what is in capture files (like Wireshark's capinfos)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

#: The capture readers (= ``hiltime.io.capture.BACKENDS``, which a test checks); spelled out
#: here so that building the parser does not import the readers (pandas, numba): ``--help`` stays fast.
BACKENDS = ("native", "scapy", "pyshark")

HELP = """\
For each pcap/pcapng FILE: the format, link types, record count, first and
last record timestamps (earliest and latest, as capinfos does; ns since the
epoch; records out of time order are counted) and duration, the UDP flows found
with their packet counts and rates, and any damage found (a truncated or
corrupted file is read up to the damage; the damage is reported with its byte
offset).  --json prints one JSON object per file (a list when several files),
with at least the keys records, first_ns, last_ns, link_types, udp_flows,
damage and protocols.  protocols: per UDP flow and per TCP direction
(reassembled: retransmissions, out-of-order segments and capture gaps counted),
the protocol detected by content (MAVLink v1/v2: CRC-checked frames carry at
least half the bytes; VILLASnode binary samples), and for MAVLink a message
table (message, system/component, frames, rate) and per sender the frames the
header seq says are missing; for VILLAS the samples, sequence gaps and the
capture-minus-origin delay.  Exit code 2 if a file is not a readable capture.
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("capinfo", help="summarise capture files (format, records, flows, damage)",
                              description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE", help="pcap or pcapng capture")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--backend", choices=BACKENDS, default="native",
                   help="reader: native (default, fast), scapy or pyshark (tshark; slow)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..io.capture import read_capture  # the readers load pandas and numba: only when used
    from ..io.capture.summary import summarize
    from ..io.protocols import flow_protocols, protocols_text
    from ..memtrim import small_pages

    docs, texts = [], []
    for path in args.files:
        # damage warnings reach stderr through the CLI's warning format; they are in the output too
        with small_pages():  # the columns and the flow groups: see hiltime.memtrim
            cap = read_capture(path, backend=args.backend)
            info, flows = summarize(cap), flow_protocols(cap)
        if args.json:
            docs.append({**info.to_dict(), "protocols": [f.to_dict() for f in flows]})
        else:
            texts.append(info.to_text() + "\n" + protocols_text(flows))
    if args.json:
        doc: Any = docs[0] if len(docs) == 1 else docs
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write("\n\n".join(texts) + "\n")
    return 0
