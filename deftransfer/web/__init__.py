"""Plotly HTML previews of a deformation transfer, from plain arrays.

``figures`` makes the plotly parts (scenes, cameras, traces, colours); ``pages``
the preview pages (pose, animation, blendshapes), ``correspondence_page`` the
correspondence's (coloured by ``pair_colors``); ``picker`` the
marker picker; ``site`` the results folder (page names, links, the index page,
plotly.js, writing); ``templates`` fills the templates of ``static/`` (HTML, CSS and
JavaScript as files) with a page's one JSON blob. Importing this package imports
nothing more: each name below imports its module on first use (a transfer without
pages only names its files with ``page_name``), and plotly only where a page is made.
"""

from __future__ import annotations

from ..lazy import lazy_attributes, public_names

#: Each module of this package -> the public names it defines.
_MODULES = {
    "pair_colors": ("correspondence_colors", "correspondence_vertex_colors"),
    "correspondence_page": ("correspondence_html",),
    "figures": ("UNMATCHED_COLOR",),
    "pages": ("animation_html", "blendshapes_html", "pose_html"),
    "picker": ("Guide", "markers_html"),
    "site": ("SITE_PAGES", "index_html", "is_plotly_js", "page_name", "plotly_js_bytes",
             "relative_link", "write_page", "write_plotly_js"),
    "templates": ("DIV_ID", "PLOTLY_JS"),
}

__all__ = sorted(public_names(_MODULES))


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _MODULES)
