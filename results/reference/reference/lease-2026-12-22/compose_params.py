from pathlib import Path

from edgeflow.params.compose import compose_params

conf = Path("/work/wt/h35/conf")
common = ["train.blind_checkpoints=0", "train.keep_checkpoints=2"]
runs = {
    "small": ["profile=reference-small", "train.max_wall_s=960", "train.num_workers=4", *common],
    "A": [
        "profile=reference",
        "policy.act.backbone_norm=batch",
        "train.max_wall_s=840",
        "train.num_workers=3",
        "train.checkpoint_every_steps=500",
        *common,
    ],
    "B": [
        "profile=reference",
        "policy.act.backbone_norm=batch",
        "policy.act.use_vae=false",
        "train.max_wall_s=840",
        "train.num_workers=3",
        "train.checkpoint_every_steps=500",
        *common,
    ],
    "C": [
        "profile=reference",
        "policy.act.backbone_norm=group",
        "policy.act.use_vae=false",
        "train.max_wall_s=840",
        "train.num_workers=3",
        "train.checkpoint_every_steps=500",
        *common,
    ],
}
for name, ov in runs.items():
    Path(f"/work/main/.gpu/cfg/{name}.yaml").write_text(compose_params(ov, conf_dir=conf))
    print(name, ov)
