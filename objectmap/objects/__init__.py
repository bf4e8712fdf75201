"""The object stages of Modayil & Kuipers: individuation, tracking, image
description (shape models, standard shape images), categorization, and the
world description. :class:`ObjectDiscovery` runs them in order per scan."""

from objectmap.objects.discovery import ObjectDiscovery, ObjectsStep

__all__ = ["ObjectDiscovery", "ObjectsStep"]
