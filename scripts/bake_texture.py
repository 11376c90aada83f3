"""Learn an object's real texture from photos with rough poses, and bake it into a textured mesh.

The same as ``texpose bake`` (``--help`` lists every option). With no arguments: the embedded
demo (offline): runs/bake_demo/{side_by_side.png, report.json, baked/obj_000001.*}. With a
dataset:

    python scripts/bake_texture.py --dataset DIR --scene-id N --obj-id K [--poses FILE] [--masks DIR] \\
        [--images 3,8,17] [--out DIR] [--resolution 1024] [--device cpu|cuda]
"""
import sys

from texpose.cli import main

if __name__ == "__main__":
    sys.exit(main(["bake", *sys.argv[1:]]))
