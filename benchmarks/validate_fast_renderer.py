"""Agreement of the fast renderer with PyBullet's TinyRenderer on random poses in procedural scenes.

Run: python benchmarks/validate_fast_renderer.py [SCENES] [POSES_PER_SCENE]
Targets: >= 98 % of pixels within 3 cm, median absolute difference < 1 cm.
"""

import json
import sys

from skena_bench.bench import renderer_agreement

if __name__ == "__main__":
    scenes = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    poses = int(sys.argv[2]) if len(sys.argv) > 2 else 25
    result = renderer_agreement(scenes, poses)
    print(json.dumps(result, indent=1))
    ok = result["pixels_within_3cm_mean"] >= 0.98 and result["median_abs_diff_m"] < 0.01
    sys.exit(0 if ok else 1)
