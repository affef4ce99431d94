"""`python -m lanebench`: Hydra entry point; one run, or a multirun when a sweep config asks."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from lanebench.config import config_dir
from lanebench.errors import LanebenchError


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def _main(cfg: DictConfig) -> float | None:
    from lanebench.app import atomic_write_text, format_summary, run

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        result = run(cfg, out_dir)
    except (LanebenchError, OmegaConfBaseException) as exc:
        message = str(exc).splitlines()[0]
        atomic_write_text(out_dir / "error.json", json.dumps({"status": "failed", "error": message}))
        print(f"lanebench: error: {message}", file=sys.stderr)
        if multirun:
            return None
        sys.exit(2)
    print(f"lanebench: {out_dir}\n{format_summary(result.summary)}")
    return result.summary.get("ate_m")


def main() -> None:
    """Console-script entry (`lanebench ...`), same as `python -m lanebench`."""
    _main()


if __name__ == "__main__":
    main()
