"""The CaT student (DESIGN section 5): camera images in, the teacher's BEV features and waypoints out.

``model``: ``StudentConfig`` and ``Student`` (the image encoder, the IPM alignment, the
BEV stages shaped like the teacher's, the teacher's planner head, the auxiliary
heads); ``geometry``: the reference points of the alignment, from the camera rig;
``agent``: the ``cat`` benchmark agent. Its loss terms are in ``policies.losses``, its
training in ``cat_gym.training.student``.
"""
