"""What every package of this project shares, at the bottom of the layers: imports nothing of ours.

- :mod:`toolkit.cli` — a frozen dataclass config parsed into a CLI whose ``--help`` is its documentation.
- :mod:`toolkit.io` — atomic writes (temp path + rename), JSON lines, checkpoints.
- :mod:`toolkit.video` — offscreen MuJoCo rendering to MP4.
- :mod:`toolkit.gl` — the one choice of offscreen OpenGL backend (made when this package is imported).
"""

from toolkit import gl as _gl

_gl.choose_offscreen_backend()
