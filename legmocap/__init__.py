"""legmocap: marker-less lower-limb motion capture with a Kinect v2 depth sensor.

The stages (see ``docs/architecture.md``)::

    capture -> session.h5 -> model build -> model.h5 -> track -> result.h5 -> export, report
"""

__version__ = "0.1.0"
