"""awac: affective workload allocation, from recordings to a trained controller."""

from mocas_tools.artifacts import package_version

__version__ = package_version()
