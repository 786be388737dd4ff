"""EHSS controllers (adaptive backstepping, sliding mode, PID), reference generator, controller node."""
