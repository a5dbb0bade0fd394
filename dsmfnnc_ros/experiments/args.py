"""Command-line parsing shared by the offline tools (dsmfnnc-identify, dsmfnnc-tune)."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose refusals are one line on stderr, ``PROG: message``, and exit code 1 (no usage dump)."""

    def error(self, message):
        print(f'{self.prog}: {message}', file=sys.stderr)
        raise SystemExit(1)
