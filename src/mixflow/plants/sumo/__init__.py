"""SUMO as the plant: the closed loop on a microsimulation (or SUMO's mesoscopic model) of the scenario.

:class:`SumoPlant` implements :class:`mixflow.plants.base.Plant`. It builds the scenario's SUMO
network (:func:`mixflow.plants.sumo.network.build_network`) and runs the simulation in a child
process (:class:`mixflow.plants.remote.Remote`: libsumo allows one simulation per process), where a
:class:`SumoSession` lives. The pieces, each a module of this package: ``plant`` (the parent's side),
``session`` (the child's: starting SUMO, departures, steps, records), ``places`` (which edge counts where),
``routes`` (mixflow's routes as SUMO edges), ``initial`` (the initial state as vehicles), ``actuators``
(gates and meters, and holding), ``detectors`` (counts and crossings), ``teleports``, ``measure`` (what the
calibration to SUMO needs). SUMO runs in steps of 1 s (``--step-length 1``, fixed ``--seed``, no
GUI), in ``meso`` mode with ``--mesosim --meso-junction-control`` (signals act on the queues),
in ``micro`` mode car-following; a vehicle stuck for ``time_to_teleport_s`` is teleported and
counted (:meth:`SumoPlant.stats`).

**Initial state.** At t = 0 the scenario's initial state is loaded as vehicles: each region
leg's share of the region's initial accumulation (:func:`mixflow.model.state.initial_state`:
the split over routes in proportion to their demand at t = 0), rounded by largest remainder so
that the region total is ``round(n_i(0))``, each vehicle on a street of the region drawn in
proportion to its lane length, evenly spaced along the street and over its lanes, routed along
the rest of its route from that leg on; each mainline cell's ``round(k(0) L_s)`` vehicles, split
over the classes present there the same way, spread along the cell's mainline lanes, routed from
the cell to the class's exit and on. On-ramps, off-ramps and origin queues start empty, as in the
model. In micro every vehicle is on the road at t = 0 (the paper's 6000 + 3000 + 340 included):
region and cell totals match the model's to the rounding (< 1 veh each), the split by route to
the rounding of each leg. Meso inserts a vehicle only into a segment below its jam threshold,
and one it cannot insert holds back the rest of its street, so a congested start is only partly
placed: of the paper's SR1 (6000 veh, above n_cr) about 3800 are on the road at t = 0 (SR2's
3000: 2700), the rest wait for insertion (their region's origin queue) and enter as room frees;
a light start (the tests' fifth of the paper's) is placed to within 1%.

**Demand.** :func:`mixflow.plants.departures.poisson_departures` with a generator seeded from the
plant's seed; each departure is added in its second with a prebuilt route
(``vehicle.add``). A region origin or destination is a random street of the region (uniform
over its streets, never the same street for both), an expressway origin its first cell, an
expressway destination its last; a region trip starts and ends at a random point of its first and last
streets. Each traveller's route: :func:`~mixflow.plants.departures.choose_route`
with the route travel times the drivers know (recomputed every step of T_s; ``[plant.sumo]
route_choice``, :mod:`mixflow.plants.route_times`: the edges' times now, or the recent trips'
experienced times), the compliance epsilon (the scenario's unless given) and the guided OD pairs of
:meth:`SumoPlant.apply`. With ``route_choice = "sumo"`` SUMO's rerouting device then reroutes a share
of the drivers who do not follow guidance on its own averaged edge times (a guided traveller is of a
vehicle type without the device); a path it picks is counted on the mixflow route it passes the same
regions and expressways as, or as having left the route set (``stats``). A mixflow route
becomes SUMO edges by the shortest paths between its waypoints
(:func:`~mixflow.plants.sumo.layout.route_waypoints`); of a boundary's links the one on the
shortest path, cached per (origin street, destination street, route).

**Actuators** (:mod:`mixflow.plants.sumo.actuators`): perimeter rate u is the green fraction of a fixed
cycle (``gate_cycle_s``); metering rate eta the same (``meter = "block"``) or a real meter's one vehicle per
lane per green (``"one_per_green"``). Guidance is the split of the compliant travellers' routes.

**Records** (:func:`mixflow.model.records.record_layout`), one row per step of T_s, from
measurements; where a column means something else than in the model, it says here:

* ``acc_R``: vehicles on region R's streets (and junctions, in micro) and on the boundary links'
  halves counted to R; ``acc_E``: vehicles on E's cells (acceleration lanes of merging cells
  included); ``ramps_E``: on E's on-ramps (queue and metered stretch) and off-ramps. At the end of
  the step.
* ``M_R``: trips ended in R plus boundary crossings out of R (passing the gate), ``F_R``:
  vehicles entering R's on-ramps, ``arrived_R``: trips ended in R, ``outflow_E``: trips ended at
  E's last cell (leaving the mainline's downstream end), ``boundary_A:B``: crossings of the gate
  A -> B, ``onramp_R:E``: vehicles leaving the metered stretch onto the mainline; all counts over
  the step / T_s (veh/s).
* ``queue_O``: vehicles due to depart but not yet inserted by SUMO (pending) with origin O.
  These are not in the model's sense held at an origin by a full region: SUMO inserts a vehicle
  once its first street has room.
* ``share_...``: the realised route shares of the step's departures of each OD pair with
  alternatives; held from the step before where the OD pair had no departure (equal shares at
  first).
* ``density_E.c``: vehicles on the cell / its length (veh/km, all lanes, as the model records it).
* ``tts_veh_s``: the sum over the step's seconds of the vehicles in the network and waiting for
  insertion (veh s), i.e. T_s times their mean over the step.
* ``conservation_error_veh``: generated - (arrived + in the network + waiting), counted vehicle
  by vehicle (an integer: 0 unless a vehicle is lost). SUMO holds a vehicle it teleports on no
  edge (in meso it may wait there for a free segment): such a vehicle counts in the network, in
  the region, cell or ramp of the edge its route is at.
* ``held_*``: 0 (not measured).

**Teleports.** SUMO teleports a vehicle stuck for ``time_to_teleport_s`` (-1: never) to the next
free edge of its route, which may lie past a red gate or meter. With ``[plant.sumo]
actuators_hold`` (the default) a vehicle whose route, from the edge it is on, still crosses a gate
or meter that is not all green is of a vehicle type SUMO never teleports (``timeToTeleport="-1"``;
its own type again once past, or once the actuator is all green), so a red gate or meter passes
nobody while teleports elsewhere still clear gridlocks; with no actuator restricting (no control)
no vehicle changes type and the run is the same as without. A teleport may also jump a counting
edge and miss one boundary or on-ramp count. Teleports are counted (SUMO's statistics) and by the
place they started from (SUMO's warnings, read from its log), and more than ``max_teleports`` fail
the run (:class:`~mixflow.plants.base.PlantFailure`). Conservation is not affected either way.
"""

from mixflow.plants.sumo.actuators import GUIDED_TYPE, PROGRAM_ID
from mixflow.plants.sumo.initial import MESO_SEGMENT_M
from mixflow.plants.sumo.plant import SumoPlant, libsumo_missing
from mixflow.plants.sumo.session import SUMO_MODES, SumoSession

__all__ = ["GUIDED_TYPE", "MESO_SEGMENT_M", "PROGRAM_ID", "SUMO_MODES", "SumoPlant", "SumoSession", "libsumo_missing"]
