"""The mocap's epoch stamps on a simulated clock: the flight controller and the link each
given a wall clock that follows it, the samples land on their exposure times, as they do in
real time (a hold's capture fits them against the IMU: 5–10 ms late, its point moved with
the drone by 0.1–0.2 mm)."""

from __future__ import annotations

from drivers.mavlink.link import AutopilotLink, open_connection
from drivers.samples import OdometrySample
from sitl.autopilot.fc import FlightController
from sitl.autopilot.flavors import FLAVORS
from sitl.autopilot.transport import open_udp_link
from sitl.servos.loopback import SimClock
from sitl.vehicle import SimConfig, VehicleSim

T0_S = 1000.0


def test_mocap_stamps_map_onto_exposures_on_a_simulated_clock() -> None:
    sim = VehicleSim(SimConfig(seed=3))
    sim.start_airborne(2.0)
    clock = SimClock(t0_s=T0_S)

    def wall() -> float:
        return clock.now() + 1.7e9

    flavor = FLAVORS["ardupilot"]
    fc_link = open_udp_link("companion", 0, default_streams_hz=flavor.companion_streams_hz)
    fc = FlightController(sim, [fc_link], flavor, clock=clock.now, boot_t_s=T0_S,
                          mocap_hz=100.0, wall_clock=wall)  # fmt: skip
    url = f"udpout:127.0.0.1:{fc_link.sock.getsockname()[1]}"
    conn = open_connection(url, source_system=1, source_component=25)
    link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": 50}, clock=clock.now,
                         wall_clock=wall)  # fmt: skip
    latency_s = sim.estimator.settings.mocap_latency_s
    got: list[OdometrySample] = []
    try:
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)
        for k in range(1, 251):  # 0.5 s of 2 ms steps, the link polled every 4 ms
            sim.step()
            clock.advance_to(T0_S + k * sim.dt_s)
            fc.tick(clock.now())
            fc.handle_readable(fc_link)
            if k % 2 == 0:
                got += [
                    s for s in link.poll(0.0)
                    if type(s) is OdometrySample and s.source == "mocap"
                ]  # fmt: skip
    finally:
        conn.close()
        fc_link.sock.close()
    assert len(got) > 20
    for s in got:
        late_s = s.rx_t_s - s.t_s  # the exposure's age when polled: latency + the poll's wait
        assert latency_s - 1e-6 <= late_s <= latency_s + 0.004 + 1e-6, (s.t_s, s.rx_t_s)
        steps = (s.t_s + latency_s - T0_S) / sim.dt_s  # sent on a physics step
        assert abs(steps - round(steps)) < 1e-3, s.t_s
