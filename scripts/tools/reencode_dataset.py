"""Copy a collected dataset with its frames stored another way: ``raw`` (the pixels, 1.6
times the disk, nothing to decode when training) or ``png`` (lossless, the collector's
default). Same frames and per-slot arrays, another content hash; the new manifest names
the source's (``recipe.reencoded_from``).

    .venv/bin/python scripts/tools/reencode_dataset.py data/train data/train_raw --encoding raw
"""

from __future__ import annotations

import argparse
import sys

from tocd_bench.data.dataset import IMAGE_ENCODINGS, Dataset, DatasetError, reencode
from tocd_bench.jobs.progress import progress_bar


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source")
    parser.add_argument("out")
    parser.add_argument("--encoding", choices=IMAGE_ENCODINGS, default="raw")
    args = parser.parse_args()
    try:
        source = Dataset(args.source, verify=False)
        with progress_bar(True, "shards") as bar:
            task = bar.add_task("re-encoding", total=len(source.shards))
            manifest = reencode(source, args.out, args.encoding, lambda: bar.advance(task))
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    c = manifest["counts"]
    print(f"{args.out}: {c['episodes']} episodes, {c['slots']} slots, {c['bytes'] / 1e9:.2f} GB, "
          f"content hash {manifest['content_hash'][:16]}…")
    return 0


if __name__ == "__main__":
    sys.exit(main())
