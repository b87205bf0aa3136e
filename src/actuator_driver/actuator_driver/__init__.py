"""Safe actuator drive for Gearbox AVC: probe summing, limits, watchdog, GMA model, hardware
bridge.
"""
