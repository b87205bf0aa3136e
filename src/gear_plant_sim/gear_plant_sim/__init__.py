"""Simulated plants for Gearbox AVC: the NASA-GRC gearbox model and the paper's FIR benchmark
(Eq. 18).
"""
