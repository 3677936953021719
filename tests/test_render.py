"""``env.render``: frames from ``mjx.Data`` states through MuJoCo's offscreen renderer.

It needs an OpenGL context, which a machine without a display gets from EGL (``MUJOCO_GL=egl``,
read when mujoco is imported): the check runs in a subprocess of its own with that variable, and
is skipped, saying why, where no EGL context can be made.
"""

import json
import subprocess
import sys

import pytest
from cli_helpers import ROOT, cli_env

SCRIPT = r"""
import json, sys
import mujoco
import numpy as np
from mujoco import mjx
try:
    mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8)
except Exception as e:  # no GL context on this machine
    print(json.dumps({"skip": f"{type(e).__name__}: {e}"})); sys.exit(0)
from expectjax import envs
env = envs.make("hopper")
mjm = env.sys.mj_model
d = mujoco.MjData(mjm); mujoco.mj_forward(mjm, d)
first = mjx.put_data(mjm, d)
d.qpos[1] += 0.5; d.qpos[2] += 0.4; mujoco.mj_forward(mjm, d)   # the hopper higher up, tilted
moved = mjx.put_data(mjm, d)
one = env.render(first, height=48, width=64)
many = env.render([first, moved, first], height=48, width=64)
print(json.dumps({
    "one_type": type(one).__name__, "one_shape": list(np.shape(one)), "one_dtype": str(np.asarray(one).dtype),
    "one_std": float(np.asarray(one, float).std()),
    "many_len": len(many), "many_shapes": [list(np.shape(f)) for f in many],
    "same_state_same_frame": bool(np.array_equal(many[0], many[2])),
    "single_equals_list": bool(np.array_equal(one, many[0])),
    "moved_differs": float(np.abs(np.asarray(many[0], float) - np.asarray(many[1], float)).mean()),
}))
"""


def test_render_frames_follow_the_state():
    res = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=cli_env({"MUJOCO_GL": "egl"}),
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if "skip" in out:
        pytest.skip(f"no EGL context for MuJoCo's renderer here ({out['skip']})")
    assert out["one_type"] == "ndarray" and out["one_shape"] == [48, 64, 3] and out["one_dtype"] == "uint8"
    assert out["one_std"] > 1.0                      # not a blank image
    assert out["many_len"] == 3 and out["many_shapes"] == [[48, 64, 3]] * 3
    assert out["same_state_same_frame"] and out["single_equals_list"]
    assert out["moved_differs"] > 0.1                # the frame follows qpos
