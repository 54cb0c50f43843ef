"""`prism-eval`: evaluate a trained model, any method's outputs, and compare runs.

    prism-eval run     --checkpoint CKPT --manifest TEST.json [--out DIR] [--device auto|cpu|cuda]
                       [--protocol prism|simcol|sfmlearner] [--max-depth 100] [--scaling median]
                       [--batch-size 16] [--strips 8] [--allow-other-maps] [--json]
    prism-eval predict --checkpoint CKPT (--video FILE [--camera CAMERA.yaml] | --store STORE --clip ID
                       | --images DIR [--fps 25]) --out DIR [--edges SPEC] [--lum SPEC] [--allow-other-maps]
                       [--depth-format png16|npy]
    prism-eval compare DIR1 DIR2 ... | SWEEP_EVAL [--baseline DIR] [--format text|markdown|latex|csv]
                       [--out FILE.md|.tex|.csv|.png|STEM ...] [--allow-mixed] [--json]
    prism-eval traj  --gt GT.txt --est EST.txt [--format tum|kitti] [--align sim3|se3|scale|none]
                     [--delta 1] [--protocol prism|simcol|sfmlearner] [--max-diff 0.01] [--json]
                     [--out DIR [--name METHOD] [--clip ID]]
    prism-eval depth --gt DIR --pred DIR|PREDICT_OUT [--format c3vd|npy|png16] [--pred-format npy|png16]
                     [--png-scale MM_PER_UNIT] [--max-depth 100] [--min-depth 0.001]
                     [--scaling median|none|FACTOR] [--json] [--out DIR [--name METHOD] [--clip ID]]

`traj` and `depth` score any method's outputs; with --out they also record them as a result
`compare` reads (prism.train.external: DIR/metrics.json, one method per folder, one clip per call).

One module per command (traj, depth, run, predict, compare), each registering on the app of
`prism.cli.eval.app`, which also holds what they share. Commands stay thin: read the files
(prism.train.trajectory_io, prism.train.depth_io), call the library (prism.train.depth_metrics,
.trajectory_metrics, .evaluate, .predict, .compare), print a table or JSON. Bad input is one
`error:` line and exit code 2.
"""

from prism.cli.eval.app import app

# Importing a command module registers its command on `app`.
from prism.cli.eval import traj, depth, run, predict, compare  # noqa: F401,E402


def main() -> None:
    """Entry point of the `prism-eval` console script."""
    app(prog_name="prism-eval")
