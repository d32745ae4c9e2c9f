"""The TCP-like baseline (``tcp``): one wide front camera and the measurements (speed, target point,
command) into a trajectory branch (4 waypoints 0.5 s apart) and a control branch whose attention over
the image follows the trajectory branch step by step, with Beta heads; at test time the two are
fused by TCP's rule (``fusion``).

``model`` (``TcpConfig``, ``Tcp``), ``losses`` (its terms), ``fusion`` (the test-time rule),
``train`` (``TcpTrainConfig``, ``cat-gym train tcp``), ``agent`` (the benchmark agent).
"""
