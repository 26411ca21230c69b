"""One synthesis segment in a process of its own: ``python -m engine.stars.segment_process JOB OUT``.

:func:`engine.stars.synthesis.isolated_segment` runs this where a segment is a task of a
Dask cluster: the pickled :class:`~engine.stars.synthesis.SegmentJob` in ``JOB`` is
synthesised by SME in this process, prepared by
:func:`~engine.stars.synthesis.prepare_sme_process` with its home in ``OUT``'s folder (a
private temporary folder), and its flux and continuum are written to ``OUT`` (npz).  The
process state SME needs therefore lives and dies here, never in the worker that
started it.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np

from engine.stars.synthesis import SegmentJob, prepare_sme_process

__all__ = ["main"]


def main(argv: list[str]) -> int:
    """Synthesise the job in ``argv[0]`` and write ``argv[1]``; the exit status."""
    if len(argv) != 2:
        print("usage: python -m engine.stars.segment_process JOB.pickle OUT.npz", file=sys.stderr)
        return 2
    src, dst = Path(argv[0]), Path(argv[1])
    job = pickle.loads(src.read_bytes())  # written by isolated_segment into its own private folder
    if not isinstance(job, SegmentJob):
        print(f"{src}: not a SegmentJob but {type(job).__name__}", file=sys.stderr)
        return 2
    prepare_sme_process(dst.parent / "sme_home")
    flux, cont = job.run()
    tmp = dst.with_suffix(".part.npz")
    np.savez(tmp, flux=flux, continuum=cont)
    tmp.replace(dst)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
