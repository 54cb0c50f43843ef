"""Named presets: every ablation of the paper is a name, not a set of flags to remember.

The nine input configurations (which maps enter DepthNet / PoseNet, after RGB):

    baseline  RGB / RGB       pe  RGB / edge     pl  RGB / lum
    de        edge / RGB      dl  lum / RGB      depl edge / lum
    dlpe      lum / edge      depe edge / edge   dlpl lum / lum

Each of them alone trains stage 2. Followed by stage 3 (PoseNet refined with the edge-guided
loss, DepthNet frozen; the rows of the paper's Table 3 marked with a dagger), each has a name
of its own, the configuration's name plus `+s3`:

    baseline+s3  pe+s3  pl+s3  de+s3  dl+s3  depl+s3  dlpe+s3  depe+s3  dlpl+s3

`prism` is `dlpe+s3` under the paper's name: its proposed model. `edgenet` trains DexiNed on
fold labels (stage 1). Any run that includes stage 3 (a `+s3` preset, or `--stage 3|all` with
any preset) uses the stage-3 edge loss: it is LossConfig's default, and a run that includes
stage 3 refuses `edge_loss: none`.
"""

from __future__ import annotations

from prism.core.errors import InputError
from prism.train.config import TrainConfig, merge

_INPUTS = {
    "baseline": ((), ()),
    "pe": ((), ("edge",)),
    "pl": ((), ("lum",)),
    "de": (("edge",), ()),
    "dl": (("lum",), ()),
    "depl": (("edge",), ("lum",)),
    "dlpe": (("lum",), ("edge",)),
    "depe": (("edge",), ("edge",)),
    "dlpl": (("lum",), ("lum",)),
}

#: The nine input configurations, in the paper's Table 3 order.
CONFIGURATIONS = tuple(_INPUTS)

#: The suffix of a configuration followed by stage 3.
WITH_STAGE3 = "+s3"

PRESETS = (*_INPUTS, *(name + WITH_STAGE3 for name in _INPUTS), "prism", "edgenet")


def preset_overrides(name: str) -> dict:
    """The config sections a preset sets, as {section: {key: value}}."""
    inputs = "dlpe" if name == "prism" else name.removesuffix(WITH_STAGE3)
    if (name == "prism" or name.endswith(WITH_STAGE3)) and inputs in _INPUTS:
        depth_maps, pose_maps = _INPUTS[inputs]
        return {"model": {"depth_maps": depth_maps, "pose_maps": pose_maps},
                "loss": {"edge_loss": "stage3"}, "run": {"stage": "all", "preset": name}}
    if name == "edgenet":
        # DexiNed's own recipe: Adam 1e-4, weight decay 1e-8, 20 epochs.
        return {"optim": {"weight_decay": 1e-8}, "data": {"colour_jitter": False},
                "run": {"stage": "1", "preset": name}}
    if name not in _INPUTS:
        raise InputError("--preset", f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    depth_maps, pose_maps = _INPUTS[name]
    return {"model": {"depth_maps": depth_maps, "pose_maps": pose_maps}, "run": {"stage": "2", "preset": name}}


def preset_config(name: str, base: TrainConfig | None = None) -> TrainConfig:
    """`base` (default: all defaults) with preset `name` applied."""
    return merge(base or TrainConfig(), preset_overrides(name), source=f"preset {name}")


def configuration_of(config: TrainConfig) -> str | None:
    """The input configuration (baseline, pe, ..., dlpl) that `config`'s maps make, or None (EdgeNet,
    or maps no configuration of the paper uses). Read from the maps, not the preset's name, so that
    a config file that changed them is described as what it trains."""
    if config.run.stage == "1":
        return None
    maps = (tuple(config.model.depth_maps), tuple(config.model.pose_maps))
    return next((name for name, inputs in _INPUTS.items() if inputs == maps), None)


def run_description(config: TrainConfig) -> str:
    """One line saying what a run trains, for its config.yaml's record (e.g. the Table 3 row)."""
    if config.run.stage == "1":
        return "EdgeNet (DexiNed) on fold labels: stage 1"
    name = configuration_of(config)
    inputs = f"input configuration {name}" if name else (
        f"inputs DepthNet RGB+{'+'.join(config.model.depth_maps) or 'nothing'}, "
        f"PoseNet RGB+{'+'.join(config.model.pose_maps) or 'nothing'}")
    joint = " with the joint edge loss (both networks trained with it in stage 2)" \
        if config.loss.edge_loss == "joint" else ""
    if config.run.stage == "all":
        row = "" if joint else ": the paper's Table 3 row marked with a dagger"
        return f"{inputs}{joint} followed by stage 3 (PoseNet refined with the edge-guided loss, DepthNet frozen){row}"
    if config.run.stage == "3":
        return f"stage 3 alone of {inputs}{joint} (PoseNet refined with the edge-guided loss, DepthNet frozen)"
    return f"{inputs}{joint}, stage 2 alone"
