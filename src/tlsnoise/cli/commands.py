"""The registry of the commands: one module per command (``add_arguments``, ``run``, ``HELP``)."""

from __future__ import annotations

from . import (
    adjust,
    analyze,
    calibrate,
    campaign,
    change,
    deform,
    demo,
    info,
    plan,
    preview,
    report_cmd,
    series,
    simulate,
    vcm,
)
from .options import progress_reporter

__all__ = ["COMMANDS", "EXAMPLES", "HELP", "progress_reporter"]

_MODULES = {
    "info": info,
    "simulate": simulate,
    "demo": demo,
    "series": series,
    "analyze": analyze,
    "report": report_cmd,
    "calibrate": calibrate,
    "preview": preview,
    "vcm": vcm,
    "adjust": adjust,
    "deform": deform,
    "change": change,
    "plan": plan,
    "campaign": campaign,
}
COMMANDS = {name: (m.add_arguments, m.run) for name, m in _MODULES.items()}
HELP = {name: m.HELP for name, m in _MODULES.items()}


EXAMPLES = {
    "info": ["tlsnoise info scan.ptx", "tlsnoise info pump.e57 --json"],
    "simulate": [
        "tlsnoise simulate --out panel --preset EH --distance 20 --yaw 70 --seed 1",
        "tlsnoise simulate --out flat --sigma-range 0.5 --fn-share-range 0.3 --hurst 0.9",
    ],
    "demo": ["tlsnoise demo", "tlsnoise demo --out /tmp/demo --svg"],
    "series": ["tlsnoise series residuals.csv --preset SH", "tlsnoise series v.npy --f-laser 273438 --json"],
    "analyze": [
        "tlsnoise analyze scan.ptx --out result --preset SH --cols 120:480",
        "tlsnoise analyze pump.e57 --out floor --cols 0:128 --box -10:10,-10:10,-1.95:-1.75 --sigma-range 1",
        "tlsnoise analyze site.las --out o --origin 512034.2,5402117.9,301.5 --preset UH",
        "tlsnoise analyze facing.ptx yawed.ptx pitched.ptx --out sources --preset EH",
        "tlsnoise analyze --targets targets.toml --out sources --preset EH",
    ],
    "report": ["tlsnoise report result", "tlsnoise report result --svg"],
    "calibrate": [
        "tlsnoise calibrate eh/ uh/ sh/ h/ --out calibration.json",
        "tlsnoise calibrate calibration.json --predict SH",
    ],
    "vcm": [
        "tlsnoise vcm result/model.json --n 500 --out vcm.npz",
        "tlsnoise vcm result/model.json --n 100000 --out blocks.npz --structured",
    ],
    "adjust": ["tlsnoise adjust scan.ptx --model result/model.json --cols 120:480"],
    "plan": [
        "tlsnoise plan --preset EH --target 20,0.5,0.5,0,0",
        "tlsnoise plan --preset EH --target 20,0.5,0.5,0,0 --target 20,0.6,0.6,70,0 --target 20,0.6,0.6,0,60",
        "tlsnoise plan --preset SH --target 5,0.5,0.5,75,0 --sigma-angle 3 --json plan.json",
    ],
    "preview": [
        "tlsnoise preview pump.e57 --out pump.png",
        "tlsnoise preview pump.e57 --out floor.png --cols 0:128 --intensity",
    ],
    "campaign": [
        "tlsnoise campaign campaign.toml --out campaign",
        "tlsnoise campaign campaign.toml --out campaign --workers 2 --quiet",
    ],
    "deform": [
        "tlsnoise deform epoch1.ptx epoch2.ptx --preset SH --cols 100:400",
        "tlsnoise deform e1.ptx e2.ptx --model result/model.json --json > test.json  # exit 1: moved",
    ],
    "change": [
        "tlsnoise change e1.ptx e2.ptx --model result/model.json --out change  # exit 1: changed",
        "tlsnoise change e1.ptx e2.ptx --sigma-range 0.3 --sigma-angle 2 --fn-share 0.6 --preset SH",
    ],
}
