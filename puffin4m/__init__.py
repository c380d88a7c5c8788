"""puffin4m: camera-centric vision-language-camera datasets from 360-degree panoramas.

The camera conventions live in `puffin4m.geometry.camera`; the stages in `puffin4m.stages`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("puffin4m")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
