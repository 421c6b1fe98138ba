"""The synthetic kart world with ground truth: the project's source of ground truth and the
embedded default of ``kartvo demo``.

``track`` (closed centre lines with lanes, from ``tracks/*.json``) → ``world`` (ground atlas,
textured walls and props) → ``render`` (fast per-camera renderer) with ``rig`` (camera presets),
``drive`` (the kart's path, controls, vibration), ``nuisances`` (glare, shadows, exposure,
noise, blur, worn lines …) and ``labels`` (lane-label ground truth); ``scene`` ties them
together, ``record`` writes a kart recording (``kartvo sim render``,
:func:`vo.sim.record.render_recording`).
"""
