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
with at least the keys records, first_ns, last_ns, link_types, udp_flows and
damage.  Exit code 2 if a file is not a readable capture.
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

    infos = []
    for path in args.files:
        # damage warnings reach stderr through the CLI's warning format; they are in the output too
        infos.append(summarize(read_capture(path, backend=args.backend)))
    if args.json:
        doc: Any = infos[0].to_dict() if len(infos) == 1 else [i.to_dict() for i in infos]
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        sys.stdout.write("\n\n".join(i.to_text() for i in infos) + "\n")
    return 0
