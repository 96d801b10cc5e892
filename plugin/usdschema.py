"""Registration of the lrInspect USD schema plugin (codeless applied API schemas).

The schema files live in ``lrplan/schemas/usd`` (plugInfo.json, generatedSchema.usda).
USD reads plugin schemas once, when the schema registry is first used, so
:func:`register` must run before the host opens its first stage; ``import lrplan`` does
it. A host may instead point ``PXR_PLUGINPATH_NAME`` at :func:`schema_dir`. Without the
schema, stages carrying the same ``inspection:`` attributes still import (read by name).
"""

from __future__ import annotations

import logging
from importlib import resources
from pathlib import Path

logger = logging.getLogger(__name__)

PLUGIN_NAME = "lrInspect"
FEATURE_API = "LrInspectionFeatureAPI"
SPHERE_API = "LrToolingSphereAPI"
CELL_API = "LrInspectionCellAPI"
API_SCHEMAS = (FEATURE_API, SPHERE_API, CELL_API)

_registered: bool | None = None


def schema_dir() -> Path:
    """Folder holding plugInfo.json and generatedSchema.usda."""
    return Path(str(resources.files("lrplan.schemas").joinpath("usd")))


def register() -> bool:
    """Register the schema plugin with USD (idempotent); return whether it is usable.

    Returns False when pxr is missing, the files are missing, or USD's schema registry
    was already built without the plugin (a stage was opened before ``import lrplan``).
    """
    global _registered
    if _registered is not None:
        return _registered
    try:
        from pxr import Plug
    except ImportError:
        logger.debug("pxr not installed; USD schema not registered")
        _registered = False
        return False
    folder = schema_dir()
    if not (folder / "plugInfo.json").is_file():
        logger.warning("USD schema files missing in %s; USD stages are read by attribute name", folder)
        _registered = False
        return False
    reg = Plug.Registry()
    if reg.GetPluginWithName(PLUGIN_NAME) is None:  # not already found via PXR_PLUGINPATH_NAME
        reg.RegisterPlugins(str(folder))
    _registered = schema_available()
    if not _registered:
        logger.warning(
            "the lrInspect USD schema could not be registered (was a Usd.Stage opened before "
            "'import lrplan'?); stages are still read by attribute name, set "
            "PXR_PLUGINPATH_NAME=%s before starting the host to get the schema", folder)
    return _registered


def schema_available() -> bool:
    """True when USD knows the lrInspect API schemas (``prim.ApplyAPI`` works)."""
    try:
        from pxr import Plug, Usd
    except ImportError:
        return False
    if Plug.Registry().GetPluginWithName(PLUGIN_NAME) is None:
        return False
    sr = Usd.SchemaRegistry()
    return all(sr.FindAppliedAPIPrimDefinition(name) is not None for name in API_SCHEMAS)
