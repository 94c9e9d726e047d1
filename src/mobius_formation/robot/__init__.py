"""Running the controller on robots: the sampled-data control loop, the safety filter, the
pre-flight, the simulated fleet, recording, and the transports (ROS 2 over Cyclone DDS, ROS 1).
May import: ``model``, ``config``, ``analysis``, ``results``, ``sim`` (never ``plotting``,
``design`` or ``cli``)."""
