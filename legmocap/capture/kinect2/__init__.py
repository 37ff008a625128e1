"""Kinect v2 over USB without libfreenect2: transport, protocol, stream, decoder, replay.

Layers (each runs on fakes below it): :mod:`.transport` (pyusb / python-libusb1 behind a
small interface), :mod:`.protocol` (commands, responses, start/stop), :mod:`.stream`
(depth frame reassembly), :mod:`.decoder` (raw phase images -> depth mm + IR),
:mod:`.replay` (libfreenect2 replay folders), :mod:`.device` (the DepthSource).
Nothing here has been run against a real sensor; see ``docs/kinect2-first-contact.md``.
"""
