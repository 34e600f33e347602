"""How much Blender to mix in, chosen by validation: the `coord_mix_share{1,3,8}` presets (the
Blender training slice repeated 1, 3 or 8 times per epoch, all from coord_mix3 at the same short
budget), trained in turn (resumable), then compared on their best epoch's sod-6 and Blender
validation means. The rule, fixed before the runs: the lowest sum of the two wins. Last line: JSON.
`make share-study` (about 3 minutes per epoch-set on 2 cores, after coord_mix3)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from atrias_perception import train


def best_epoch(log: Path) -> dict:
    """The logged epoch training kept (train.py selects on the pooled validation mean)."""
    epochs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    epochs = [e for e in epochs if "val_mean_cm" in e]
    if not epochs:
        raise SystemExit(f"{log}: no validated epoch")
    return min(epochs, key=lambda e: e["val_mean_cm"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--runs", type=Path, default=Path("data/train"))
    args = parser.parse_args(argv)
    rows = {}
    for repeat in train.BLENDER_SHARE_REPEATS:
        preset = f"coord_mix_share{repeat}"
        if train.main(["--preset", preset, "--data", str(args.data), "--out", str(args.runs / preset), "--resume"]) != 0:
            return 1
        epoch = best_epoch(args.runs / preset / "train_log.jsonl")
        rows[repeat] = {"epoch": epoch["epoch"], "val_sod6_mean_cm": round(epoch["val_dataset_mean_cm"], 3),
                        "val_blender_mean_cm": round(epoch["val_extra_mean_cm"], 3),
                        "val_pct_above_5cm": round(epoch["val_pct_above_5cm"], 2)}
    chosen = min(rows, key=lambda r: rows[r]["val_sod6_mean_cm"] + rows[r]["val_blender_mean_cm"])
    print("Blender repeats per epoch: sod-6 validation / Blender validation (mean |error|, cm)")
    for repeat, row in rows.items():
        print(f"  {repeat}: {row['val_sod6_mean_cm']:.3f} / {row['val_blender_mean_cm']:.3f}"
              f"{'  <- chosen' if repeat == chosen else ''}")
    print(json.dumps({"extra_repeat": {str(r): v for r, v in rows.items()}, "chosen_extra_repeat": chosen}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
