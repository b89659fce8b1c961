"""VILLASnode binary samples for synthetic pairs (the layout of :mod:`hiltime.io.villas`).

The plant (a simulator behind a VILLASnode ``socket`` node) sends one sample per round:
``sequence`` = the round, the origin timestamp = the plant's clock at its tick (when the
sample was made, before the plant's execution time), and a few float32 values.  The
controller is a VILLASnode path looped back (``in`` -> ``out``), as a VILLAS echo or a
co-simulator answering each sample: VILLASnode keeps a forwarded sample's ``sequence``
and origin timestamp (its ``fix`` hook only fills in what is missing; the ``ts`` hook,
which would overwrite the origin, is not on by default), so each reply carries the
sequence and origin of the sample it used.  Before its first sample a path has nothing
to send: ticks before the first arrival send no reply.  Header byte 0 is ``0x02`` (the
version in the low nibble, type 0 = data), as in VILLASnode's own recorded ``lab3.pcap``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..io.villas import HEADER, MSG_VERSION

I64 = npt.NDArray[np.int64]
#: float32 values per sample: a three-phase voltage and a frequency.
VALUES = 4


def samples(sequence: I64, origin_ns: I64, rng: np.random.Generator, source_index: int = 0) -> npt.NDArray[np.uint8]:
    """``uint8[n, 16 + 4 * VALUES]``: one VILLAS binary sample per row (big-endian).

    Examples
    --------
    >>> rows = samples(np.array([7]), np.array([1_000_000_002]), np.random.default_rng(0))
    >>> rows.shape, rows[0, :16].tobytes().hex()
    ((1, 32), '02000004000000070000000100000002')
    """
    seq = np.asarray(sequence, np.int64)
    org = np.asarray(origin_ns, np.int64)
    n = seq.shape[0]
    head = np.zeros(n, dtype=[("b0", "u1"), ("src", "u1"), ("len", ">u2"), ("seq", ">u4"), ("sec", ">u4"), ("nsec", ">u4")])
    head["b0"] = MSG_VERSION  # low nibble, type 0 (data)
    head["src"] = source_index
    head["len"] = VALUES
    head["seq"] = (seq & 0xFFFFFFFF).astype(np.uint32)
    head["sec"] = (org // 1_000_000_000).astype(np.uint32)
    head["nsec"] = (org % 1_000_000_000).astype(np.uint32)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    vals = np.stack([230.0 * np.sqrt(2) * np.sin(phase + k * 2 * np.pi / 3) for k in range(3)]
                    + [50.0 + rng.normal(0.0, 0.01, n)], axis=1).astype(">f4")
    out = np.empty((n, HEADER + 4 * VALUES), np.uint8)
    out[:, :HEADER] = head.view(np.uint8).reshape(n, HEADER)
    out[:, HEADER:] = vals.view(np.uint8).reshape(n, 4 * VALUES)
    return out


__all__ = ["VALUES", "samples"]
