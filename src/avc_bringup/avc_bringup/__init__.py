"""Graph descriptions, launcher, recorder, player, in-process pipeline and reports of Gearbox
AVC.
"""
