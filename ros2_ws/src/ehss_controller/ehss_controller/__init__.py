"""EHSS controllers (adaptive backstepping, sliding mode, PID), reference generator and the controller node."""
