"""`python -m lanebench`: Hydra entry point; one run, or a multirun when a sweep config asks."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from lanebench.config import completed_summary, config_dir, config_fingerprint, register_resolvers
from lanebench.errors import LanebenchError

register_resolvers()
# For hydra/launcher=ray(_local): keep a local Ray on loopback and send no usage statistics.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def _main(cfg: DictConfig) -> float | None:
    from lanebench.app import atomic_write_text, format_summary, run

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    fingerprint = config_fingerprint(cfg)
    finished = completed_summary(out_dir, fingerprint) if cfg.resume else None
    if finished is not None:
        print(f"lanebench: {out_dir}: already complete for this config, skipped (resume=false reruns it)")
        return finished.get("ate_m")
    (out_dir / "error.json").unlink(missing_ok=True)
    try:
        result = run(cfg, out_dir, fingerprint=fingerprint)
    except (LanebenchError, OmegaConfBaseException) as exc:
        message = str(exc).splitlines()[0]
        atomic_write_text(out_dir / "error.json", json.dumps({"status": "failed", "error": message}))
        print(f"lanebench: error: {message}", file=sys.stderr)
        if multirun:
            return None
        sys.exit(2)
    except KeyboardInterrupt:
        print(f"lanebench: interrupted; the frames done so far are in {out_dir / 'per_frame.partial.csv'}", file=sys.stderr)
        sys.exit(130)
    print(f"lanebench: {out_dir}\n{format_summary(result.summary)}")
    return result.summary.get("ate_m")


def main() -> None:
    """Console-script entry (`lanebench ...`), same as `python -m lanebench`."""
    _main()


if __name__ == "__main__":
    main()
