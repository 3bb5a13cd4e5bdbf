"""Plotly HTML previews of a deformation transfer, from plain arrays.

``figures`` makes the plotly parts (scenes, cameras, traces, colours); ``pages``
the preview pages (pose, animation, blendshapes), ``correspondence_page`` the
correspondence's (coloured by ``correspondence_colors``); ``picker`` the
marker picker; ``site`` the results folder (page names, links, the index page,
plotly.js, writing); ``templates`` fills the templates of ``static/`` (HTML, CSS and
JavaScript as files) with a page's one JSON blob. Importing this package does not
import plotly.
"""

from .correspondence_colors import correspondence_colors, correspondence_vertex_colors
from .correspondence_page import correspondence_html
from .figures import UNMATCHED_COLOR
from .pages import animation_html, blendshapes_html, pose_html
from .picker import Guide, markers_html
from .site import (
    SITE_PAGES,
    index_html,
    is_plotly_js,
    page_name,
    plotly_js_bytes,
    relative_link,
    write_page,
    write_plotly_js,
)
from .templates import DIV_ID, PLOTLY_JS

__all__ = [
    "DIV_ID",
    "Guide",
    "PLOTLY_JS",
    "SITE_PAGES",
    "UNMATCHED_COLOR",
    "animation_html",
    "blendshapes_html",
    "correspondence_colors",
    "correspondence_html",
    "correspondence_vertex_colors",
    "index_html",
    "is_plotly_js",
    "markers_html",
    "page_name",
    "plotly_js_bytes",
    "pose_html",
    "relative_link",
    "write_page",
    "write_plotly_js",
]
