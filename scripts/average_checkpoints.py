"""Average the weights of a run's last checkpoints into one policy checkpoint.

    python scripts/average_checkpoints.py RUN_DIR --last N --out avg.pt
    python scripts/average_checkpoints.py CKPT.pt CKPT.pt [...] --out avg.pt

At a small learning rate a policy drifts from checkpoint to checkpoint more than it
improves (docs/results.md, "The 3 cm stride arm, continued"); the uniform mean of the
networks' weights and the normalizers' statistics over the last N numbered checkpoints
(``RUN_DIR/checkpoints/iter_*.pt``) smooths that drift
(``magwarp.rl.average_checkpoints``). The result is a learner checkpoint like any other:
``magwarp eval --policy avg.pt`` evaluates it, ``magwarp export`` exports it, and a resume
from it continues with the latest checkpoint's optimizer. The file is written atomically.
Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def run_checkpoints(run: Path, last: int) -> list[Path]:
    """The last ``last`` numbered checkpoints of a run folder, oldest first."""
    found = sorted((run / "checkpoints").glob("iter_*.pt"))
    if len(found) < last:
        raise ValueError(f"{run}: {len(found)} numbered checkpoints, --last asks for {last}")
    return found[-last:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("inputs", nargs="+", type=Path, help="a run folder, or checkpoints")
    parser.add_argument("--last", type=int, default=0, help="with a run folder: how many")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    from magwarp.errors import MagwarpError
    from magwarp.rl.checkpoint import (
        average_checkpoints,
        load_checkpoint,
        save_checkpoint_data,
    )

    try:
        if len(args.inputs) == 1 and args.inputs[0].is_dir():
            if args.last < 2:
                raise ValueError("a run folder needs --last N with N >= 2")
            paths = run_checkpoints(args.inputs[0], args.last)
        else:
            if args.last:
                raise ValueError("--last goes with one run folder, not with checkpoint files")
            if len(args.inputs) < 2:
                raise ValueError("give at least two checkpoints to average")
            paths = list(args.inputs)
        avg = average_checkpoints([load_checkpoint(p) for p in paths])
        save_checkpoint_data(args.out, avg)
    except (MagwarpError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    its = avg["extra"]["averaged_from"]
    print(f"averaged {len(its)} checkpoints (iterations {its[0]}..{its[-1]}) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
