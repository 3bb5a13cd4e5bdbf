"""The commands, one module each, on files: thin functions from options to a report.

============  ==========================================  ================================
command       function                                    module
============  ==========================================  ================================
correspond    :func:`run_correspond`                      :mod:`.correspond`
transfer      :func:`run_transfer`, :func:`transfer_arrays`  :mod:`.transfer`
run, demo     :func:`run_config`, :func:`run_demo`        :mod:`.run`, :mod:`.demo`
markers       :func:`run_markers`                         :mod:`.markers`
arkit         :func:`run_arkit`                           :mod:`.arkit`
view          :func:`run_view`                            :mod:`.view`
inspect       :func:`describe`                            :mod:`.inspect`
blender       ``run_blender_addon``                       :mod:`deftransfer.blender.packaging`
batch         :func:`deftransfer.batch.run_batch`         :mod:`deftransfer.batch`
============  ==========================================  ================================

Each reads and checks all its inputs first, computes, then stages all its outputs as
temporary files and renames them into place together (:mod:`deftransfer.output.commit`): a
failure leaves no result behind and never destroys an earlier one. ``blender`` and
``batch`` live with what they drive, above the commands (a front end, as the CLI and
the add-on are, and Dask's tasks). What the commands share is
below them, in modules that import no command: the report and its notes
(:mod:`.report`), the staging and the streaming loop (:mod:`.streaming`), the pages
(:mod:`.pages`), the reference meshes picked by name (:mod:`.references`). They take
the option groups of :mod:`deftransfer.settings`; progress goes to
:mod:`deftransfer.progress`.

The names are imported on first use (``deftransfer --help`` loads none of them).
"""

from __future__ import annotations

from ..lazy import lazy_attributes, public_names

#: Each command module (of this package) -> the public names it defines.
_LAZY = {
    "correspond": ("run_correspond", "load_settings"),
    "transfer": ("run_transfer", "transfer_arrays"),
    "run": ("run_config",),
    "demo": ("run_demo", "DEMO_CONFIG"),
    "markers": ("run_markers",),
    "arkit": ("run_arkit",),
    "view": ("run_view",),
    "inspect": ("describe",),
    "references": ("picked_references",),
    "report": ("Report", "finish_interrupted", "slow_factorisation_notes"),
    "streaming": ("Within",),
}

__all__ = public_names(_LAZY)


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY)
