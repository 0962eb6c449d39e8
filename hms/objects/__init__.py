"""Object models: the library interface and its sources."""

from hms.objects.library import ObjectLibrary, ObjectModel, StablePose

__all__ = ["ObjectLibrary", "ObjectModel", "StablePose"]
