"""The object stages of Modayil & Kuipers: individuation, tracking, image
description (shape models, standard shape images), categorization, and the
world description. :class:`ObjectDiscovery` runs them in order per scan."""

from objectmap.lazy import exports_of, lazy_exports

__getattr__ = lazy_exports(__name__, {
    **exports_of("objectmap.objects.discovery", "ObjectDiscovery", "ObjectsStep"),
})

__all__ = ["ObjectDiscovery", "ObjectsStep"]
