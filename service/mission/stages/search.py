"""Mission stage: the search (seed slides 26-30): stops until every target is found, back to the reference
after a find, a long excursion or a lost pose; frontier scans when the known space is covered."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

from factors.measurements import target
from service.mission.baselines import GreedyCoveragePlanner, LawnmowerPlanner, RandomWalkPlanner
from service.mission.config import DrivePhase, Planner
from service.mission.coverage import ConfigGrid, CoverageState, StencilCache, apply_stop, coverage_on_map
from service.mission.drive import DriveOutcome, pose_estimate
from service.mission.results import HomingKind
from service.mission.sic import SingleImageCover

log = logging.getLogger(__name__)

MAX_STUCK_RETURNS = 2
"""returns to the reference in a row for a robot the map cannot take anywhere, before the search gives up."""


def _scaled_sic(sic: SingleImageCover, s: float) -> SingleImageCover:
    return replace(sic, u_axis=sic.u_axis * s, v_axis=sic.v_axis * s)


class SearchStage:
    """The search of `MissionState`."""

    def planner(self, sic: SingleImageCover, stencils: StencilCache):
        """The configured stop planner; ours over `stencils` (the search's cache for `sic`)."""
        c = self.cfg
        if c.planner is Planner.OURS:
            return GreedyCoveragePlanner(stencils, self.rng, c.candidate_spacing_m, c.stop_cost_m,
                                         search_unknown=c.search_unknown)
        if c.planner is Planner.LAWNMOWER:
            return LawnmowerPlanner(c.lawnmower_spacing_m)
        return RandomWalkPlanner(self.rng, c.random_max_step_m, c.max_stops)

    def _declare_found(self, tid: int, found: list[int], not_found: set[int]) -> tuple[int, float]:
        """A target homed onto: into `found`, a checkpoint, the progress line; returns (images, travel_m)."""
        from service.mission.checkpoint import MissionStage

        not_found.discard(tid)
        found.append(tid)
        self.checkpoint(MissionStage.SEARCH, found)
        self.ctx.progress("target-found", target_id=tid, targets_found=len(found),
                          targets_total=len(self.target_features), images_taken=self.drv.images)
        return self.drv.images, self.drv.travel_m

    def map_here_if_off_map(self) -> bool:
        """After a homing into a room no scan has mapped, scan there, so the map has the way back."""
        if self.scans_done >= self.cfg.max_scans or not self.off_map():
            return False
        return self.explore(here_if_off_map=True)

    def search(self, sic: SingleImageCover, found_before=()):
        """Stops until every target is found (or the planner and its fallback give up). `found_before`: a
        resumed mission's targets already found; its stops (restored) give the coverage so far. A
        checkpoint follows every find and every frontier scan."""
        from service.mission.checkpoint import MissionStage

        ctx, cfg = self.ctx, self.cfg
        room = self.room
        caches: dict[tuple[int, float], tuple[SingleImageCover, StencilCache]] = {}

        def stencils(s: SingleImageCover) -> StencilCache:
            # one cache per cover and cell size for the whole search (a stencil depends on nothing else):
            # a new cache at every regrid built the same stencils again, a sixth of a room mission's
            # planning CPU (the cover is kept with its cache, so its id is not reused)
            key = (id(s), room.resolution_m)
            if key not in caches:
                caches[key] = (s, StencilCache(s, room.resolution_m, max_radius_m=cfg.sic_reach_m))
            return caches[key][1]

        def replay():
            # the coverage of every stop so far under the table on `grid`, and a planner over it
            nonlocal state, cache, planner
            state = CoverageState.empty(grid)
            cache = stencils(sic)
            for st in self.stops:  # none in a new mission; a resumed one replays its coverage
                apply_stop(state, cache, st)
            planner = self.planner(sic, cache)

        grid = ConfigGrid.from_room(room, cfg.search_unknown)
        state = cache = planner = None
        replay()

        def regrid():
            # a new scan grew the map: rebuild the grid, replay the coverage so far, go on
            nonlocal room, grid, explore_declined, explore_now
            room = self.room
            grid = ConfigGrid.from_room(room, cfg.search_unknown)
            replay()
            explore_declined = explore_now = False
            unreached.clear()
            self.checkpoint(MissionStage.SEARCH, found)

        return_due = False  # a return to the reference put off until a scan made away from it was tried
        explore_declined = False  # no frontier could be taken: stops until the map grows
        explore_now = False  # a homing onto a target seen failed: a frontier scan before the next stop
        unreached: set[int] = set()  # targets whose homing failed since the map last grew
        no_path = 0  # planned stops in a row the map had no path to
        stuck_returns = 0  # returns to the reference since the last drive that reached its stop
        found: list[int] = [int(t) for t in found_before]
        not_found = set(self.target_features) - set(found)
        last_find = (self.drv.images, self.drv.travel_m)
        since_ref = 0
        fallback = 0
        self.measure_drives(DrivePhase.SEARCH)

        def found_here(tid: int) -> None:
            # a target homed onto from a stop: declared, and the room it stands in mapped when no scan has
            nonlocal last_find, return_due
            last_find = self._declare_found(tid, found, not_found)
            if self.map_here_if_off_map():
                regrid()
                return_due = True  # the scan's own images are tried on the targets here first

        skips = 0
        while not_found and len(self.stops) < cfg.max_stops:
            if self.pending_hits:  # a room stop's recognised targets, one at a time (checkpointed between)
                tid, heading = self.pending_hits.pop(0)
                if tid not in not_found:
                    continue
                if cfg.home_on_targets:
                    ok = self.home_from_view(tid, heading)  # where and as the scan image saw it
                    scanned = ok and self.map_here_if_off_map()
                    if scanned:
                        regrid()
                    # the scan's other targets are seen from its origin, a scan made here from here: back to
                    # the reference once they have been tried (or now, when the pose is lost)
                    if scanned or (self.pending_hits and not self.lost()):
                        return_due = True
                    else:
                        self.return_to_reference()
                        since_ref, return_due = 0, False
                    if not ok:
                        continue
                last_find = self._declare_found(tid, found, not_found)
                continue
            if self.pending_room_pairs:
                origin, pairs = self.pending_room_pairs.pop(0)
                if not cfg.use_room_images or not pairs:
                    continue
                done, hit = self.room_stop(origin, pairs, not_found, room)
                apply_stop(state, cache, done)
                ctx.map_changed(room, coverage_on_map(state.grid, state.yes, room))
                self.pending_hits = list(hit)
                self.checkpoint(MissionStage.SEARCH, found)  # the targets it recognised survive a restart
                continue
            if return_due:  # put off until the scans made away from the reference were tried on the targets
                self.return_to_reference()
                since_ref, return_due = 0, False
                continue
            if since_ref > 0 and self.lost():
                self.return_to_reference()
                since_ref = 0
            p = pose_estimate(ctx)
            plan = planner.next_stop((p[0], p[1]), room, state)
            if plan is None and since_ref > 0:
                # before a new scan or a fallback pass: back where the pose is known, then plan again
                self.return_to_reference()
                since_ref = 0
                continue
            if plan is None and self.scans_done < cfg.max_scans and self.explore():
                regrid()
                continue
            if (plan is not None and not explore_declined and self.scans_done < cfg.max_scans
                    and isinstance(planner, GreedyCoveragePlanner)
                    and (explore_now or planner.diminishing(cfg.explore_gain_fraction))):
                # the known space gives little more per stop, or a target seen could not be reached: a
                # frontier first, from where the pose is known
                if not self.frontier_left():
                    explore_declined = True
                    continue
                if since_ref > 0:
                    self.return_to_reference()
                    since_ref = 0
                    continue
                if explore_now:
                    log.info("targets %s seen but not reached: exploring first", sorted(unreached))
                else:
                    log.info("the next stop gains %.1f m^2rad, under %.2f of the best %.1f: exploring first",
                             planner.last_gain_m2rad, cfg.explore_gain_fraction, planner.peak_gain_m2rad)
                if self.explore():
                    regrid()
                    continue
                explore_declined = True  # no frontier could be taken: the stops go on
                continue
            if plan is None and stuck_returns < MAX_STUCK_RETURNS and room.join_cell(p[0], p[1]) is None:
                # no hop from here onto the free space (bumps that closed nothing all around): whatever the
                # map still holds is out of reach, so back to the reference (or a target recognised) first
                log.info("no clear hop from (%.2f, %.2f) onto the map's free space: back to the reference",
                         p[0], p[1])
                self.return_to_reference()
                since_ref, stuck_returns = 0, stuck_returns + 1
                continue
            if plan is None:
                if fallback >= 2 or cfg.planner is not Planner.OURS:
                    log.info("planner %s has no stop left; %d targets not found", planner.name, len(not_found))
                    break
                # the SIC was optimistic here: re-cover with a smaller one (same shape, scaled)
                fallback += 1
                small = _scaled_sic(sic, cfg.fallback_sic_scale ** fallback)
                state = CoverageState.empty(grid)
                state.visited_xy.extend((st.x_m, st.y_m) for st in self.stops)
                cache = stencils(small)
                planner = self.planner(small, cache)  # ours (only ours falls back)
                log.info("coverage exhausted with %d targets missing: fallback pass %d", len(not_found), fallback)
                continue
            if self.drive_to((plan.x_m, plan.y_m)) is DriveOutcome.NO_PATH:
                no_path += 1
                if no_path >= 2 and stuck_returns < MAX_STUCK_RETURNS:
                    # two planned stops in a row with no path from here: the start is the trouble (the robot
                    # stands where the map cannot take it from), not the stops; back where the pose is known
                    log.info("no path from here to %d planned stops in a row: back to the reference", no_path)
                    self.return_to_reference()
                    since_ref, no_path, stuck_returns = 0, 0, stuck_returns + 1
                    continue
                room.free[room.cell_of(plan.x_m, plan.y_m)] = False
                continue
            no_path = stuck_returns = 0
            p = pose_estimate(ctx)
            if (skips < cfg.max_unreached_skips and math.hypot(p[0] - plan.x_m, p[1] - plan.y_m) > 0.5
                    and any(math.hypot(p[0] - st.x_m, p[1] - st.y_m) < 0.3 for st in self.stops)):
                # the stop was not reached and the robot stands where it already imaged: 12 images would add
                # nothing; the unreached position is dropped from the map instead
                skips += 1
                room.free[room.cell_of(plan.x_m, plan.y_m)] = False
                continue
            plan = replace(plan, x_m=float(p[0]), y_m=float(p[1]))
            self.stops.append(plan)
            since_ref += 1
            # a target whose homing failed since the map last grew is looked for again after the next scan
            # (seen through a doorway into unmapped space, the homing's straight steps meet the wall)
            looking = not_found - unreached if unreached and self.frontier_left() else not_found
            shot = self.run_stop(plan, looking, len(self.stops) - 1)
            hit = shot.hits
            # only the images actually taken cover anything (a find interrupts the stop)
            done = replace(plan, headings_rad=plan.headings_rad[:shot.images_taken],
                           dists_m=plan.dists_m[:shot.images_taken])
            self.stops[-1] = done
            apply_stop(state, cache, done)
            ctx.map_changed(room, coverage_on_map(state.grid, state.yes, room))
            ctx.progress("coverage", stop=len(self.stops), targets_found=len(found),
                         targets_total=len(self.target_features), images_taken=self.drv.images,
                         covered=round(state.covered_fraction(), 3))
            for tid in hit:
                if cfg.home_on_targets:
                    if not (self.home_onto(HomingKind.TARGET, tid, self.target_features[tid], target(tid))
                            or self.home_via_ray(tid)):
                        # seen but not reached: keep searching for it, through a frontier scan first
                        unreached.add(tid)
                        explore_now = True  # taken by ours only (the greedy planner's check below)
                        continue
                found_here(tid)
            if shot.lead is not None and self.follow_lead(shot.lead):
                # a view that saw a target Maybe only led to it (when it does not, the target is not one seen
                # and not reached: a Maybe is no sighting)
                hit = [shot.lead.target_id]
                found_here(hit[0])
            # back to the reference after a find, or after a long excursion (drift, slide 30), whatever the planner
            if not_found and not return_due and ((cfg.home_on_targets and hit)
                                                 or since_ref >= cfg.max_stops_per_excursion):
                self.return_to_reference()
                since_ref = 0
        return found, state, last_find
