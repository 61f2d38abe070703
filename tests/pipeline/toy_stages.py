"""Small stages that exercise the runner (the real stages are tested in tests/stages/)."""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass

import numpy as np

from pipeline.io.imageio import read_image
from pipeline.run.stage import Outcome, Stage


@dataclass(frozen=True)
class ToyCorrectConfig:
    scale: float = 1.0


class ToyCorrect(Stage):
    name = "correct"
    version = 1
    needs = ()
    Config = ToyCorrectConfig

    def run(self, ctx):
        image, _ = read_image(ctx.image_path)
        np.save(ctx.out / "scaled.npy", (image * ctx.config.scale).astype(np.float32))


@dataclass(frozen=True)
class ToyDetectConfig:
    threshold: float = 0.5
    sleep_s: float = 0.0
    fail: bool = False
    die_once_marker: str = ""  # a file: the first process to run detect creates it and dies


class ToyDetect(Stage):
    name = "detect"
    version = 1
    needs = ("correct",)
    Config = ToyDetectConfig

    def run(self, ctx):
        img = np.load(ctx.inputs["correct"] / "scaled.npy", allow_pickle=False)
        (ctx.out / "partial.txt").write_text("started\n")
        time.sleep(ctx.config.sleep_s)
        marker = ctx.config.die_once_marker
        if marker and not os.path.exists(marker):
            open(marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        if ctx.config.fail:
            raise RuntimeError("toy failure")
        count = int(np.sum(img > ctx.config.threshold * np.nanmax(img)))
        (ctx.out / "count.json").write_text(json.dumps({"count": count}))
        if count == 0:
            return Outcome.no_fix("nothing above threshold")
        return None


@dataclass(frozen=True)
class ToyResectConfig:
    seed: int = 0


class ToyResect(Stage):
    name = "resect"
    version = 2
    needs = ("detect",)
    Config = ToyResectConfig

    def run(self, ctx):
        count = json.loads((ctx.inputs["detect"] / "count.json").read_text())["count"]
        fix = {"schema": "selenofix.fix/1", "image_id": ctx.image_id, "status": "fixed",
               "frame": "MOON_ME", "position_km": [1800.0, 0.0, float(count)]}
        (ctx.out / "fix.json").write_text(json.dumps(fix))
        (ctx.out / "camera.tsai").write_text(f"VERSION_4\nPINHOLE\nC = 1800000 0 {count}\n")


TOY_STAGES = [ToyCorrect, ToyDetect, ToyResect]
TOY_CONFIGS = {s.name: s.Config for s in TOY_STAGES}
