"""Adaptive controllers for Gearbox AVC: the modified FxLMS with Q(z), standard FxLMS and the
Eriksson baseline.
"""
