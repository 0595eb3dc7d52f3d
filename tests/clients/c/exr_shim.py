#!/usr/bin/env python3
"""Run rc_tracer behind today's ``raycheck suite --tracer`` ({scene} in, EXR out).

    python exr_shim.py RC_TRACER SCENE.yaml OUT.exr

TODO(lead): once the suite substitutes {scene_json} and honours the capabilities'
"image_output": "npy" (reports.contract.run_tracer), run the client directly:
``raycheck suite --tracer "rc_tracer {scene_json} -o {out}" --capabilities auto`` and drop this shim.
"""

import subprocess
import sys
import tempfile
from pathlib import Path

from raycheck.exporters.canonical import to_json
from raycheck.tracer import load_scene
from raycheck.tracer.imageio import read_npyd, write_image


def main() -> int:
    exe, scene_path, out = sys.argv[1:4]
    with tempfile.TemporaryDirectory(prefix="rc-shim-") as tmp:
        js = Path(tmp) / "scene.json"
        js.write_text(to_json(load_scene(scene_path)))
        npyd = Path(tmp) / "out.npyd"
        npyd.mkdir()
        r = subprocess.run([exe, str(js), "-o", str(npyd)])
        if r.returncode != 0:
            return r.returncode
        write_image(out, read_npyd(npyd))
    return 0


if __name__ == "__main__":
    sys.exit(main())
