"""Make a vision-only copy of a replay buffer: every key except the tactile ones.

    python examples/vision_only_copy.py test.zarr test_vision_only.zarr [--overwrite]

This is the kind of store `felt augment` is for (a vision-only dataset); the demo uses it to
generate tactile data for held-out episodes whose real tactile data it then scores against.
"""

from __future__ import annotations

import argparse
import sys

from feltcli import ReplayBuffer
from feltcli.base.errors import FeltError


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("source")
    parser.add_argument("dest")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing destination")
    args = parser.parse_args()
    try:
        source = ReplayBuffer.open(args.source)
        keys = [k for k in source.keys() if "tactile" not in k]
        source.copy_to(args.dest, keys=keys, overwrite=args.overwrite).close()
    except FeltError as exc:
        print(f"error: {exc.one_line()}", file=sys.stderr)
        return 2
    print(f"wrote {args.dest}: {source.n_episodes} episodes, {source.n_steps} frames, keys {', '.join(keys)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
