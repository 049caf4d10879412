"""The recorder: the one package that imports rerun.

Nodes write typed records (runtime/records.py) to capture files (runtime/recording.py); this
package draws them: ``render.py`` (one function per record type) and ``beliefs.py`` (the Beliefs
view), ``blueprint.py`` (the default layout), ``session.py`` (files in, one stream out, errors
counted), ``cli.py`` (``python -m hysense.recorder``, which the launcher starts as a process and
``hysense render`` runs afterwards), ``screenshots.py`` (the viewer's pictures of a run).
Finished recordings are read through ``rrd.py``, the one reader of Rerun files: ``inspect.py``
(``hysense inspect``) and ``report.py`` (``hysense report``, the paper's Fig. 7), commands the
launcher runs as ``python -m hysense.recorder.inspect`` and ``python -m hysense.recorder.report`` (``command.py``),
and the MCAP export (bridge/mcap_export.py).
"""
