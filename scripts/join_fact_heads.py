"""Join scene-fact heads trained on one frozen tgcp trunk into one checkpoint.

    python scripts/join_fact_heads.py OUT_DIR RUN_DIR:FACT,FACT RUN_DIR:FACT ...

writes OUT_DIR/model.pt with the heads of each RUN_DIR's model.pt that predict a fact named
there, each kept for those facts (a RUN_DIR may be an earlier join), and OUT_DIR/recipe.json
with each part's training recipe; the part whose head predicts light_stop gives its
calibrated go level (scripts/calibrate_go.py), if it has one. Install it with
scripts/install_checkpoint.py as a trained run.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tocd_bench_plugins.agents.tgcp import join_head_checkpoints


def main(out: str, *parts: str) -> None:
    pairs = []
    for part in parts:
        run, sep, facts = part.partition(":")
        if not sep or not facts:
            raise SystemExit(f"error: {part!r} is not RUN_DIR:FACT[,FACT...]")
        pairs.append((str(Path(run) / "model.pt"), tuple(facts.split(","))))
    command = " ".join(["python scripts/join_fact_heads.py", out, *parts])
    try:
        print(f"joined {join_head_checkpoints(pairs, out, command)}")
    except ValueError as exc:  # a missing, corrupt or mismatched checkpoint
        raise SystemExit(f"error: {exc}") from None


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
