"""U-HMR: human mesh recovery from an arbitrary number of uncalibrated views.

Importing `model` is cheap: no FastAPI, trimesh, OpenCV or GL at module level.
"""

__version__ = "0.1.0"
