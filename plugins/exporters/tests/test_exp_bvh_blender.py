"""BVH exporter read back by Blender's own BVH importer (slow suite; ``make test-slow`` installs Debian's blender)."""

import json
import shutil
import subprocess
import textwrap

import numpy as np
import pytest

from fsglove_sdk.hand import load_hand_model
from fsglove_sdk.hand.fast import FastHand

from fsglove_exporters.bvh import BvhExporter, mixamo_joint_names

pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("blender") is None, reason="blender is not installed")]

# Blender's importer converts from the file's axes to its own (Z up); naming Blender's own axes as
# the file's makes that conversion the identity, so bone heads are in the exporter's world frame.
IMPORT_SCRIPT = textwrap.dedent("""
    import builtins, json, sys
    import bpy
    from io_anim_bvh import import_bvh
    # Debian's Blender 3.4 runs its BVH importer on Python 3.11, which no longer has open()'s "rU" mode.
    import_bvh.open = lambda file, mode="r", *a, **k: builtins.open(file, mode.replace("U", ""), *a, **k)
    bvh_path, out_path, frames = sys.argv[-3], sys.argv[-2], int(sys.argv[-1])
    bpy.ops.import_anim.bvh(filepath=bvh_path, axis_forward="Y", axis_up="Z", global_scale=1.0, frame_start=1,
                            use_fps_scale=False, rotate_mode="NATIVE", update_scene_fps=False)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    scene = bpy.context.scene
    heads = []
    for i in range(frames):
        scene.frame_set(1 + i)
        heads.append({b.name: list(arm.matrix_world @ b.head) for b in arm.pose.bones})
    json.dump({"frame_range": list(arm.animation_data.action.frame_range), "heads": heads}, open(out_path, "w"))
""")


@pytest.mark.parametrize("side", ["right", "left"])
def test_blender_imports_the_bones_onto_the_hand_models_joints(tmp_path, request, side):
    sim = request.getfixturevalue(f"sim_{side}")
    frames = request.getfixturevalue(f"frames_{side}")[::10][:20]
    path = tmp_path / "hand.bvh"
    BvhExporter(str(path)).write_all(frames)
    script, out = tmp_path / "import_bvh.py", tmp_path / "heads.json"
    script.write_text(IMPORT_SCRIPT)
    run = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script), "--",
                          str(path), str(out), str(len(frames))], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["frame_range"] == [1, len(frames)]  # one key per BVH frame
    names = mixamo_joint_names(frames[0].hand)
    hand = FastHand(load_hand_model(side), sim.profile.betas)
    worst = 0.0
    for f, heads in zip(frames, got["heads"], strict=True):
        _, joints, _ = hand.forward(f.pose, transl=f.world_p_wrist - hand.joints_rest[0], with_vertices=False)
        assert set(heads) == set(names)
        worst = max(worst, max(np.linalg.norm(np.array(heads[names[j]]) - joints[j]) for j in range(16)))
    assert worst < 1e-6, f"Blender's bone heads are {worst * 1e6:.3f} µm from the model's joints"  # 1 µm (Blender keeps float32)
