"""``valex-actor``: steps Gymnasium environments and streams rollouts to the learner.

The training actor arrives with the M1 end-to-end work; until then this entry point says so."""

import sys


def main(argv=None) -> int:
    print("valex-actor: the training actor is not implemented yet; `valex probe` checks the transport",
          file=sys.stderr)
    return 2
