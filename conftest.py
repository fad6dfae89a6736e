"""Session setup loaded before the doctests (``geomap/``) and ``tests/`` are collected.

Triton's interpreter is chosen when triton is imported: on a machine without CUDA, the Triton
kernel's doctests and tests run under it (``TRITON_INTERPRET=1``, on CPU tensors); with CUDA they
run compiled. Without triton, its kernel module is not collected for doctests.
"""
import importlib.util
import os

import torch

if "TRITON_INTERPRET" not in os.environ and not torch.cuda.is_available():
    os.environ["TRITON_INTERPRET"] = "1"

collect_ignore = [] if importlib.util.find_spec("triton") else ["geomap/render/_kernel_triton.py"]
