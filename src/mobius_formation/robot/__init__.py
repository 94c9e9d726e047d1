"""Running the controller on robots: the sampled-data control loop (with the safety filter of
``sim.safety_filter``), the pre-flight, the simulated fleet, recording, and the transports
(ROS 2 over Cyclone DDS, ROS 1).  May import: ``model``, ``config``, ``analysis``,
``results``, ``sim`` (never ``plotting``, ``design`` or ``cli``)."""
