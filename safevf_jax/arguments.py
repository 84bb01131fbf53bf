"""The argument parser of every command: a bad argument is one line and exit status 2."""

from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser without the usage block before an error: the error
    alone, on one line of stderr, then exit status 2."""

    def error(self, message):
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
