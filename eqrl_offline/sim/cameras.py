"""Camera frames from MuJoCo for recording and for a policy in the closed loop.

:class:`CameraRig` renders named scene cameras offscreen (EGL headless), with shadows and multisampling off; ``eqrl
record --camera`` writes its frames, and :class:`CameraEnv` gives a policy the same frames of the current state at
every query, so a policy sees in eval what it saw in its recorded data. ``--camera [FEATURE=]CAMERA`` maps a policy's
image feature to a scene camera; a feature ``observation.images.X`` maps to camera ``X`` when the scene has one.
"""

from __future__ import annotations

import numpy as np

from eqrl_offline.data.inputs import Inputs, InputSpec
from eqrl_offline.errors import EqrlError


def scene_cameras(env) -> list[str]:
    model = env.unwrapped.model
    return [model.camera(i).name for i in range(model.ncam)]


class CameraRig:
    """Offscreen renders of named MuJoCo cameras at (height, width), frames (H, W, 3) uint8."""

    def __init__(self, env, cameras: tuple[str, ...], size: int | tuple[int, int], flag: str = "--camera"):
        import mujoco

        names = scene_cameras(env)
        for c in cameras:
            if c not in names:
                raise EqrlError(flag, f"camera {c!r} not in this scene; cameras are: {', '.join(names)}")
        model = env.unwrapped.model
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        h, w = (size, size) if isinstance(size, int) else size
        most = (model.vis.global_.offheight, model.vis.global_.offwidth)
        if cameras and (h > most[0] or w > most[1]):
            raise EqrlError("--image-size", f"{h}x{w} is larger than this scene's off-screen buffer, "
                                            f"{most[0]}x{most[1]} (height x width) at most")
        self.env = env
        self.cameras = cameras
        self.renderer = mujoco.Renderer(model, h, w) if cameras else None

    def render(self, cam: str) -> np.ndarray:
        self.renderer.update_scene(self.env.unwrapped.data, camera=cam)
        return self.renderer.render().copy()

    def frames(self) -> dict[str, np.ndarray]:
        return {f"observation.images.{cam}": self.render(cam) for cam in self.cameras}

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()


IMAGES = "observation.images."


def parse_camera_map(items: list[str], flag: str = "--camera") -> dict[str, str]:
    """``["observation.images.corner=corner2", "topview", ...]`` -> {feature: camera}; a bare CAMERA is the feature
    observation.images.CAMERA."""
    out: dict[str, str] = {}
    for text in items:
        key, sep, cam = text.partition("=")
        if not sep:
            cam = text.removeprefix(IMAGES)
            key = IMAGES + cam
        if not key or not cam or key == IMAGES:
            raise EqrlError(flag, f"{text!r} is not [FEATURE=]CAMERA, e.g. corner2 or observation.images.corner=corner2")
        if key in out:
            raise EqrlError(flag, f"feature {key!r} is mapped twice")
        out[key] = cam
    return out


def recorded_cameras(items: list[str], flag: str = "--camera") -> tuple[str, ...]:
    """The cameras ``eqrl record`` renders, in order: each into the feature observation.images.CAMERA (a FEATURE= of
    another name is refused, so that a recorded feature is always named after its camera)."""
    mapping = parse_camera_map(items, flag)
    for key, cam in mapping.items():
        if key != IMAGES + cam:
            raise EqrlError(flag, f"{key}={cam}: record names each image feature after its camera ({IMAGES}{cam})")
    return tuple(mapping.values())


def resolve_cameras(spec: InputSpec, mapping: dict[str, str], scene: list[str], where: str) -> dict[str, str]:
    """The scene camera of every image feature the policy takes, checked against the scene (``where`` names it)."""
    extra = [k for k in mapping if k not in spec.images]
    if extra:
        raise EqrlError("--camera", f"{extra[0]!r} is not an image feature of the policy; it takes "
                                    f"{', '.join(spec.images) or 'no images'}")
    out = {}
    for key in spec.images:
        cam = mapping.get(key, key.rsplit(".", 1)[-1])
        if cam not in scene:
            how = f"--camera {key}={cam}" if key in mapping else f"no --camera {key}=CAMERA was given"
            raise EqrlError("--camera", f"the policy needs {key!r}; {where} has no camera {cam!r} ({how}); its cameras "
                                        f"are: {', '.join(scene)}")
        out[key] = cam
    return out


class CameraEnv:
    """An env wrapper whose ``policy_inputs()`` are the mapped cameras' frames of the current state, rendered at the
    policy's (H, W), and the task string: what the elastic loop hands a policy that takes images or language."""

    def __init__(self, env, cameras: dict[str, str], spec: InputSpec, task_text: str):
        self.env = env
        self.spec = spec
        self.task_text = task_text
        sizes = {tuple(spec.images[k][1:]) for k in cameras}
        self.rigs = {hw: CameraRig(env, tuple(sorted(set(cameras.values()))), hw, flag="--camera") for hw in sizes}
        self.cameras = cameras

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def reset(self, **kw):
        return self.env.reset(**kw)

    def step(self, action):
        return self.env.step(action)

    def policy_inputs(self) -> Inputs:
        images = {k: self.rigs[tuple(self.spec.images[k][1:])].render(cam).transpose(2, 0, 1)[None]
                  for k, cam in self.cameras.items()}
        return Inputs(images, [self.task_text] if self.spec.task else None)

    def close(self) -> None:
        for r in self.rigs.values():
            r.close()
        self.env.close()
