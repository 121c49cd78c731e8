"""Using behavior vocabularies.

Owns: concatenation and forward-model synthesis, trajectory and controller encoding
(classification and imitation through a vocabulary), and retargeting plus PD-servo tracking
on the pybullet humanoid. Pure compute; motion comes in and goes out as ``ingest.Motion``.
"""
