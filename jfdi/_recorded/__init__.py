"""The recorded-data stage (``jfdi detect``, :func:`jfdi.detect`, :func:`jfdi.identify`):
detection, isolation and identification on recorded measurements, end to end.

Above the study stage (whose calibration and detection rule a ``--study`` uses), the replay
and identification stages and the report stage (the figure), like :mod:`jfdi._run`.

- ``pipeline``: :func:`detect` and :func:`identify`, the entry points.
- ``thresholds``: the thresholds, given, a study's, or calibrated on healthy simulations.
- ``study_rule``: a study's detection rule on recorded data (:class:`StudyRule`).
- ``replay``: the residual families replayed over the record, and their trajectories.
- ``decision``: each family's alarm, score and threshold; the rule without a study.
- ``identification``: the candidates of an isolated pattern and their identification.
- ``result``: :class:`Detection`, its JSON and its three files.
"""
