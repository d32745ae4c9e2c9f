"""The LBC-like baseline (``lbc``): a camera student distilled from the outputs alone of the
``basic`` BEV teacher, for all six commands (LBC's "white box" phase).

It is the CaT student (``policies.student``) with every term but the outputs switched off, so it is
a config (``train.LbcTrainConfig``, ``cat-gym train lbc``) and an agent (``agent.LbcAgent``), not a
copy of the student.
"""
