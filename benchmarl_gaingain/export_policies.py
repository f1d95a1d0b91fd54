"""Export trained BenchMARL runs as policy files: policies/<algorithm>/<architecture>/<group>.pt

    python -m benchmarl_gaingain.export_policies multirun/2026-12-13/10-00-00 --out policies

Every folder below the given ones that holds BenchMARL checkpoints is one run; its latest
checkpoint is reloaded (with the hydra config saved next to it) and each group's policy is
written with its task, algorithm and model configs and the frames it was trained for.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List

from benchmarl.hydra_config import reload_experiment_from_file

from benchmarl_gaingain.policy_io import export_group_policies, model_name


def latest_checkpoints(roots: List[Path]) -> List[Path]:
    runs = {}
    for root in roots:
        if not root.exists():
            raise FileNotFoundError(f"run folder {root} does not exist")
        for checkpoint in root.rglob("checkpoints/checkpoint_*.pt"):
            frames = int(checkpoint.stem.removeprefix("checkpoint_"))
            run = checkpoint.parent.parent
            if run not in runs or frames > runs[run][0]:
                runs[run] = (frames, checkpoint)
    if not runs:
        raise FileNotFoundError(f"no BenchMARL checkpoints (checkpoints/checkpoint_*.pt) under {roots}")
    return [checkpoint for _, checkpoint in sorted(runs.values(), key=lambda fc: str(fc[1]))]


def export_runs(roots: List[Path], out: Path) -> Dict[Path, Dict[str, Path]]:
    written = {}
    for checkpoint in latest_checkpoints(roots):
        experiment = reload_experiment_from_file(str(checkpoint))
        algorithm = type(experiment.algorithm_config).__name__.removesuffix("Config").lower()
        folder = out / algorithm / model_name(experiment.model_config)
        written[checkpoint] = export_group_policies(experiment, folder)
        print(f"{checkpoint} ({experiment.total_frames} frames) -> {folder}")
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="hydra run or multirun folders")
    parser.add_argument("--out", type=Path, default=Path("policies"))
    args = parser.parse_args()
    export_runs(args.runs, args.out)


if __name__ == "__main__":
    main()
