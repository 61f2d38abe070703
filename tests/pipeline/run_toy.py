"""Run the toy pipeline in a separate process (for the kill and concurrency tests)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from toy_stages import TOY_CONFIGS, TOY_STAGES  # noqa: E402

from pipeline.core.config import load_settings  # noqa: E402
from pipeline.run.runner import run_image  # noqa: E402

if __name__ == "__main__":
    image, out, *overrides = sys.argv[1:]
    settings = load_settings([], overrides, stage_configs=TOY_CONFIGS, default_file=None)
    result = run_image(image, settings=settings, out_dir=out, stages=TOY_STAGES)
    print(json.dumps({"status": result.status,
                      "actions": {r.name: r.action for r in result.stages},
                      "keys": {r.name: r.key for r in result.stages}}))
