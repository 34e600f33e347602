"""Hyper-parameter study at a short budget (paper Sec. IV-C): dropout, BatchNorm, L2 on the
dense layers, kernel sizes 2/3/4/6/2x4, one more conv block. Every variant trains with the
same seed, data subset and budget; the table reports Table II metrics on the test split.
Last line: JSON. `make hparam-study` (add `--downsample 1` for full resolution on a GPU).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from atrias_perception.dataset import SODataset
from atrias_perception.inference import CM, downsample_images, predict, to_tensor
from atrias_perception.network import build_network, count_parameters
from atrias_perception.train import TrainConfig, error_table, loss_terms

# name: (architecture, network config fields, training overrides)
VARIANTS = {
    "baseline (4x4, BN, L2 dense)": ("paper", {}, {}),
    "dropout 0.2": ("paper", {"dropout": 0.2}, {}),
    "no BatchNorm": ("paper", {"batchnorm": False}, {}),
    "no L2": ("paper", {}, {"l2_dense": 0.0}),
    "kernel 2x2": ("paper", {"kernel": (2, 2)}, {}),
    "kernel 3x3": ("paper", {"kernel": (3, 3)}, {}),
    "kernel 6x6": ("paper", {"kernel": (6, 6)}, {}),
    "kernel 2x4": ("paper", {"kernel": (2, 4)}, {}),
    "extra conv block": ("paper", {"blocks": 4}, {}),
    "coordinate network (ours, same budget)": ("coord", {}, {"l2_dense": 1e-4, "loss": "mse+nll"}),
}


def train_variant(architecture: str, network: dict, config: TrainConfig, train_x, train_y, epochs: int):
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = build_network(architecture, network, *train_x.shape[1:3]).to(memory_format=torch.channels_last)
    with torch.no_grad():
        model.output.bias[0] = float(train_y.mean() * CM)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.lr_decay)
    for _ in range(epochs):
        model.train()
        order = rng.permutation(len(train_x))
        for start in range(0, len(order) - config.batch_size + 1, config.batch_size):
            idx = np.sort(order[start:start + config.batch_size])
            out = model(to_tensor(train_x[idx])).float()
            loss = loss_terms(out, torch.from_numpy(train_y[idx] * CM), config.loss)
            reg = config.l2_dense * sum((w ** 2).sum() for w in model.dense_weights())
            optimizer.zero_grad(set_to_none=True)
            (loss + reg).backward()
            optimizer.step()
        scheduler.step()
    return model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/sod"))
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--train-images", type=int, default=2000)
    parser.add_argument("--test-images", type=int, default=2000)
    parser.add_argument("--downsample", type=int, default=2)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--only", nargs="*", default=None, help="variant names to run")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    data = SODataset(args.data)
    train_x, train_y = data.split("train")
    test_x, test_y = data.split("test")
    train_x = downsample_images(train_x[:args.train_images], args.downsample)
    train_y = train_y[:args.train_images]
    test_x = downsample_images(test_x[:args.test_images], args.downsample)
    test_y = test_y[:args.test_images]
    rows = []
    for name, (architecture, network, overrides) in VARIANTS.items():
        if args.only and name not in args.only:
            continue
        config = dataclasses.replace(TrainConfig(lr=args.lr, bf16=False), **overrides)
        started = time.perf_counter()
        try:
            model = train_variant(architecture, network, config, train_x, train_y, args.epochs)
        except ValueError as error:
            rows.append({"variant": name, "skipped": str(error)})
            print(f"{name:32s} skipped: {error}", flush=True)
            continue
        pred, _ = predict(model, test_x, bf16=False)
        row = {"variant": name, "parameters": count_parameters(model), **error_table(pred, test_y),
               "train_time_s": round(time.perf_counter() - started, 1)}
        rows.append(row)
        print(f"{name:32s} params {row['parameters']:>9,}  mean {row['mean_cm']:6.2f} cm  std {row['std_cm']:6.2f}  "
              f">5 cm {row['pct_above_5cm']:6.2f} %  max {row['max_cm']:6.2f} cm  ({row['train_time_s']} s)", flush=True)
    print(json.dumps({"epochs": args.epochs, "train_images": len(train_x), "test_images": len(test_x),
                      "downsample": args.downsample, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
