"""Synthetic subject and Kinect v2 depth renderer with ground truth (``docs/simulator.md``).

``body`` the subject (closed surfaces, skinning, landmarks) · ``rig`` bone poses and skinning ·
``motions`` the motion library · ``render`` ray casting · ``noise`` the Kinect v2 error model ·
``effects`` the switches (``SimEffects``, levels ideal / clean / realistic) · ``tissue`` soft
tissue · ``simulator`` one recording (``TrialSimulator``) · ``truth`` ground truth · ``scan``
the static scan and scan camera paths · ``stream`` the live simulated source.
"""
