"""Training throughput (pictures per second, Adam steps on random pictures) of the paper's network
at full size (223 x 149, batch 50, `make train PRESET=paper`) and of the coordinate network at
112 x 75 (batch 64), in float32 and, where the CPU has native bfloat16, under bf16 autocast as
train.py runs it there. Two threads, as training uses. Last line: JSON."""

import json
import time

import torch

from atrias_perception.inference import bf16_is_fast
from atrias_perception.network import build_network

CASES = (("paper", {}, 149, 223, 50), ("coord", {}, 75, 112, 64))


def pictures_per_s(architecture: str, network: dict, height: int, width: int, batch: int, bf16: bool,
                   warm_up: int = 2, steps: int = 6) -> float:
    torch.manual_seed(0)
    model = build_network(architecture, network, height, width).to(memory_format=torch.channels_last).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    images = torch.rand(batch, 3, height, width).contiguous(memory_format=torch.channels_last)
    labels = 20.0 + 80.0 * torch.rand(batch)  # centimetres, as training sees them
    for step in range(warm_up + steps):
        if step == warm_up:
            start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(images)
        loss = ((out[:, 0].float() - labels) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return batch * steps / (time.perf_counter() - start)


def main():
    torch.set_num_threads(2)
    native = bf16_is_fast()
    result = {"threads": 2, "native_bf16": native, "models": {}}
    for architecture, network, height, width, batch in CASES:
        name = f"{architecture}_{width}x{height}"
        row = result["models"][name] = {"batch": batch}
        for bf16 in (False, True) if native else (False,):  # emulated bf16 is ~50x slower: not measured
            key = "bf16_pictures_per_s" if bf16 else "fp32_pictures_per_s"
            row[key] = round(pictures_per_s(architecture, network, height, width, batch, bf16), 1)
        print(f"{name:16s} batch {batch}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k != "batch"), flush=True)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
