"""Train one retraction policy with PPO and export it for nnverify.

    python -m examples.retraction.train --penalised all --seed 0 --out runs/safe
    python -m examples.retraction.train --penalised none --seed 0 --out runs/unsafe
    python -m examples.retraction.train --penalised T1L,T1R,T2L --out runs/policy4
    python -m examples.retraction.train --penalised all --verified --out runs/verified   # guided.py: beyond the paper
    python -m examples.retraction.train --help    # every field of ppo.Args is an option

Run it from the repository root. Writes ``policy.onnx`` (the actor: 8 scaled observations in, 9 logits
out, 3 per axis), ``checkpoint.onnx`` (the actor half-way through training), ``curve.csv`` (one row per
epoch) and ``args.json``. Check it with
``nnverify check OUT/policy.onnx examples/retraction/results/properties.yaml``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated

import numpy as np
import onnx
import torch
import tyro
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from .env import LIMITS
from .ppo import Agent, Args, train


@dataclass(frozen=True)
class Cli:
    """Train one retraction policy with PPO and export it for nnverify."""

    out: Path
    """output folder"""
    args: Annotated[Args, tyro.conf.arg(name="")] = field(default_factory=Args)
    """the trainer's settings (``ppo.Args``), one option per field"""


def parse_args(argv=None) -> tuple[Args, Path]:
    """The command line as ``(args, out)``; ``--penalised`` is read by :func:`parse_penalised`."""
    cli = tyro.cli(Cli, args=argv, prog="python -m examples.retraction.train")
    return replace(cli.args, penalised=parse_penalised(" ".join(cli.args.penalised))), cli.out


def parse_penalised(text: str) -> tuple:
    """``all``, ``none`` or a comma/space separated list of limit names (``T1L,T1R``; Θ1L works too)."""
    if text == "all":
        return LIMITS
    if text == "none":
        return ()
    names = tuple(n.strip().replace("Θ", "T").replace("θ", "T") for n in text.replace(",", " ").split())
    bad = [n for n in names if n not in LIMITS]
    if bad:
        raise SystemExit(f"error: unknown limit(s) {', '.join(bad)}; expected 'all', 'none' or names from "
                         f"{', '.join(LIMITS)}")
    return names


def export_actor(actor: nn.Sequential, path: Path) -> None:
    """Write the actor (Linear/ReLU layers, and a final Tanh for the "tanh" head) as ONNX: input
    ``obs`` (batch, 8), output ``logits`` (batch, 9), or ``actions`` (batch, 3) after the Tanh; one
    ``Gemm`` per linear layer. Built with ``onnx.helper`` from the float32 weights, so the file is
    byte-for-byte reproducible and needs no exporter."""
    linears = [m for m in actor if isinstance(m, nn.Linear)]
    tanh = isinstance(actor[-1], nn.Tanh)
    nodes, weights, x = [], [], "obs"
    for k, lin in enumerate(linears):
        last = k == len(linears) - 1
        weights += [numpy_helper.from_array(lin.weight.detach().numpy().astype(np.float32), f"W{k}"),
                    numpy_helper.from_array(lin.bias.detach().numpy().astype(np.float32), f"b{k}")]
        pre = "logits" if last and not tanh else f"z{k}"
        nodes.append(helper.make_node("Gemm", [x, f"W{k}", f"b{k}"], [pre], transB=1))
        if last and tanh:
            nodes.append(helper.make_node("Tanh", [pre], ["actions"]))
        if not last:
            nodes.append(helper.make_node("Relu", [pre], [f"h{k}"]))
            x = f"h{k}"
    graph = helper.make_graph(
        nodes, "retraction_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", linears[0].in_features])],
        [helper.make_tensor_value_info("actions" if tanh else "logits", TensorProto.FLOAT,
                                       ["batch", linears[-1].out_features])],
        weights)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="nnverify-retraction")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def write_curve(curve, path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(curve[0]))
        w.writeheader()
        w.writerows(curve)


def run(args: Args, out: Path, quiet: bool = False) -> dict:
    """Train with ``args`` and write the artifacts into ``out``; returns the last epoch's metrics."""
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)

    def log(row):
        if not quiet and (row["epoch"] % 25 == 0 or row["epoch"] == args.epochs):
            print(f"epoch {row['epoch']:4d}  return {row['charts/return']:8.1f}  success "
                  f"{row['charts/success']:.2f}  crossings/episode {row['charts/crossings']:.2f}  "
                  f"{row['charts/seconds']:.0f} s", flush=True)

    agent, checkpoint, curve = train(args, log)
    export_actor(agent.actor, out / "policy.onnx")
    half = Agent(args.hidden, head=args.head)
    half.actor.load_state_dict(checkpoint)
    export_actor(half.actor, out / "checkpoint.onnx")
    write_curve(curve, out / "curve.csv")
    meta = asdict(args)
    meta["scene"] = asdict(args.scene)
    (out / "args.json").write_text(json.dumps(meta, indent=1, default=list) + "\n")
    return curve[-1]


def main(argv=None):
    args, out = parse_args(argv)
    last = run(args, out)
    print(f"wrote {out}/policy.onnx, checkpoint.onnx, curve.csv ({last['charts/seconds']:.0f} s)")


if __name__ == "__main__":
    main()
