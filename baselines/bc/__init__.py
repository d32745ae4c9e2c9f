"""The behaviour-cloning baseline (``bc``): the three cameras trained on the expert's own labels,
no teacher (CILRS-like: an image encoder, speed and command, per-command branches).

It is the teacher's behaviour-cloning task (``cat_gym.training.teacher.TeacherTask``: the expert's
waypoints on the recorded command's branch, the command head, the brake classifier) with the CaT
student's camera model (``policies.student``) in place of the BEV teacher: a config
(``train.BcTrainConfig``, ``cat-gym train bc``) and an agent (``agent.BcAgent``), not a copy.
"""
