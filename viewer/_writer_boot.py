"""Imported once by the forkserver of :mod:`viewer.process_sink` (its preload), never otherwise.

* Ctrl-C: the forkserver copies its SIGINT disposition *as it is after the preload* into every
  process it forks, so ignoring SIGINT here makes each writer process ignore it from its very
  first instruction (a Ctrl-C reaches the whole process group; the tracking process then
  closes its writers cleanly). The forkserver itself ignores SIGINT anyway.
* Start cost: rerun, pyarrow, numpy and the sink's modules are imported here once (~2 s,
  ~180 MB shared copy-on-write), so a writer process starts in ~10 ms instead of ~2 s.
"""

import signal

signal.signal(signal.SIGINT, signal.SIG_IGN)

import viewer.logger  # noqa: E402,F401
import viewer.process_sink  # noqa: E402,F401
