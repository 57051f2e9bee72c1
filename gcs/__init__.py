"""gcs: ground station, onboard software and simulator for GPS-denied MAV swarms.

Implements the system of Saska et al., "System for deployment of groups of unmanned micro
aerial vehicles in GPS-denied environments using onboard visual relative localization",
Autonomous Robots 2016.  The package map, the import rule and the conventions are in
docs/ARCHITECTURE.md.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gcs")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+src"

__all__ = ["__version__"]
