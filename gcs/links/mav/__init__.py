"""MAVLink services, one module per service (as PX4's ``src/modules/mavlink/`` keeps them).

Shared by the ground station, the onboard process (component 191) and the simulated autopilot:

=========================  =======================================================================
module                     service
=========================  =======================================================================
``dialect``                the pymavlink dialect of the ground side (ardupilotmega, MAVLink 2)
``params``                 the one parameter-value codec (cast / bytewise, every integer type,
                           exact bits), :class:`~gcs.links.mav.params.ParamMeta` (type, range,
                           unit, description) and its range check
``param_client``           parameters from the ground: list, get, verified set, storage
``param_server``           parameters served by a component as PX4 serves them (onboard 191)
``metadata``               every vehicle parameter's range, unit, description; the range check
``commands``               COMMAND_LONG bursts with retries, REQUEST_MESSAGE (ground side)
``missions``               mission upload / download / clear (ground side); the file formats
                           are :mod:`gcs.links.missions`
``telemetry``              what the ground keeps per vehicle (:class:`VehicleState`)
``timesync``               TIMESYNC answers and round-trip probes
``ftp``                    MAVLink FTP: the NAK a vehicle without files answers
``peers``                  a vehicle's telemetry peers: alive, bounded, not made by spoofing
``keys``                   SETUP_SIGNING from the ground (keys, packers, checks:
                           :mod:`gcs.links.signing`)
``endpoint``               one component's MAVLink endpoint on a URL (encoder, parser, tlog
                           hook): what the onboard process talks through
``station``                the ground station's core (links, threads, vehicles, routing)
=========================  =======================================================================

Links and URLs are :mod:`gcs.links.transport`.  Compositions:

* the ground station, :class:`gcs.links.ground.GroundStation`: ``station`` + ``commands`` +
  ``param_client`` + ``missions`` + ``keys`` (+ ``telemetry``, ``timesync``);
* the onboard process's component 191, :class:`gcs.onboard.relay.GroundRelay`: an ``endpoint``
  with ``param_server`` over the store :class:`gcs.onboard.params.OnboardParams`;
* the simulated autopilot, :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`: its own
  services in ``gcs.sim_vehicle.mav_*`` (core, commands, params, missions, telemetry) with
  ``ftp``, ``peers`` and ``metadata`` from here.  It keeps its own integer encoder (:mod:`gcs.sim_vehicle.px4_params`) on
  purpose, so that one bug is not on both ends; both are tested against third-party decoders.
"""
