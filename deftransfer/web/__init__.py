"""Plotly HTML previews of a deformation transfer, from plain arrays.

``figures`` makes the plotly parts (scenes, cameras, traces, colours); ``pages``
the preview pages (pose, animation, blendshapes), ``correspondence_page`` the
correspondence's (coloured by ``correspondence_colors``); ``picker`` the
marker picker; ``site`` the results folder (page names, links, the index page,
plotly.js, writing); ``templates`` fills the templates of ``static/`` (HTML, CSS and
JavaScript as files) with a page's one JSON blob. Importing this package imports
nothing more: each name below imports its module on first use (a transfer without
pages only names its files with ``page_name``), and plotly only where a page is made.
"""

from __future__ import annotations

from ..lazy import lazy_attributes

#: Each public name -> the module of this package that defines it.
_MODULES = {
    "correspondence_colors": "correspondence_colors",
    "correspondence_vertex_colors": "correspondence_colors",
    "correspondence_html": "correspondence_page",
    "UNMATCHED_COLOR": "figures",
    "animation_html": "pages",
    "blendshapes_html": "pages",
    "pose_html": "pages",
    "Guide": "picker",
    "markers_html": "picker",
    "SITE_PAGES": "site",
    "index_html": "site",
    "is_plotly_js": "site",
    "page_name": "site",
    "plotly_js_bytes": "site",
    "relative_link": "site",
    "write_page": "site",
    "write_plotly_js": "site",
    "DIV_ID": "templates",
    "PLOTLY_JS": "templates",
}

__all__ = sorted(_MODULES)


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _MODULES)
