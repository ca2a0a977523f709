"""The live web viewer (``fsglove view``): calibration guide, posed hand, robot, IMU health.

``state`` holds the logic (testable without a browser), ``hand_geometry`` /
``robot_geometry`` / ``robot_view`` compute what is drawn, ``scene`` draws it
with viser and ``app`` runs it all on a source. Import the submodules directly;
viser is imported only by ``scene`` and ``app``.
"""
