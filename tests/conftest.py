"""Shared test set-up.

Tests render the synthetic world in the pytest process (an EGL context of Mesa's llvmpipe)
and, in the same process, run the learned extractors; torchvision's extension crashes when it
is loaded after such a context exists, so it is loaded first
(placecam.synth.render_frames.load_before_egl).
"""

from placecam.synth.render_frames import load_before_egl

load_before_egl()
