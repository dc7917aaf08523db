"""ViP3D model parts (one module each) and ``build_model``, which wires them."""
from vip3d.model.vip3d import FrameOutput, ViP3D, build_model

__all__ = ["FrameOutput", "ViP3D", "build_model"]
