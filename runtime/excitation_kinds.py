"""The excitation kinds by name, without numpy or scipy.

:mod:`avis.runtime.excitation` builds and plays the signals (numpy, scipy.signal); ``avis ctl
excitation`` and ``avis commission`` only offer the names, and import this module so that they
start without those libraries (issue 28: a command line that starts in a blink).
"""
from __future__ import annotations

#: Every kind ``excitation start`` accepts.
KINDS = ("random", "multisine", "sweep")
#: Kinds played in Hadamard-signed blocks of whole periods.
BLOCK_KINDS = ("multisine", "sweep")
