"""RepRapFirmware 3 config.g lines for a head and rotary platform (contract section "Firmware")."""

from __future__ import annotations

from mnslice.config import Config


def u_steps_per_degree(cfg: Config) -> float:
    """Motor full steps x microsteps x gear ratio / 360 (thesis table 5: 15:70 pinion and gear)."""
    m = cfg.machine
    return m.u_motor_steps * m.u_microsteps * (m.u_gear_teeth / m.u_pinion_teeth) / 360.0


def machine_limits(cfg: Config) -> dict[str, dict[str, float]]:
    """RepRapFirmware's limit M-codes and their values per axis, in the units the codes take:
    ``M201`` accelerations (mm/s^2, U deg/s^2), ``M203`` maximum speeds and ``M566`` jerks
    (mm/min, U deg/min). ``E`` is per drive (one value for all of them)."""
    m = cfg.machine
    return {
        "M201": {"X": m.accel_xy, "Y": m.accel_xy, "Z": m.accel_z, "U": m.accel_u, "E": m.accel_e},
        "M203": {"X": m.max_speed_xy * 60, "Y": m.max_speed_xy * 60, "Z": m.max_speed_z * 60,
                 "U": m.max_speed_u * 60, "E": m.max_speed_e * 60},
        "M566": {"X": m.jerk_xy * 60, "Y": m.jerk_xy * 60, "Z": m.jerk_z * 60,
                 "U": m.jerk_u * 60, "E": m.jerk_e * 60},
    }


def config_g_lines(cfg: Config) -> list[str]:
    m, h = cfg.machine, cfg.head
    n = h.nozzles
    drives = ":".join(str(4 + k) for k in range(n))
    tool_drives = ":".join(str(k) for k in range(n))
    heaters = ":".join(str(1 + k) for k in range(n))
    ones = ":".join("1" for _ in range(n))
    offs = cfg.head.offset_array()
    u = {code: axes["U"] for code, axes in machine_limits(cfg).items()}
    return [
        f"; mnslice firmware lines: {n}-nozzle {h.layout} head on a rotary platform (RepRapFirmware 3)",
        "M83                                  ; relative extrusion (colon E values need it)",
        f"M584 X0 Y1 Z2 E{drives}             ; drives: X, Y, Z and one per nozzle",
        "M584 U3 R1 S1                        ; U = the platform, a rotary axis (R1) on driver 3",
        f"M92 U{u_steps_per_degree(cfg):.4f}                      ; steps/degree: "
        f"{m.u_motor_steps:g} steps x {m.u_microsteps:g} microsteps x {m.u_gear_teeth:g}/{m.u_pinion_teeth:g} / 360",
        f"M203 U{u['M203']:.0f}                         ; U max speed, deg/min",
        f"M201 U{u['M201']:.0f}                            ; U acceleration, deg/s^2",
        f"M566 U{u['M566']:.0f}                            ; U jerk, deg/min",
        f"M563 P0 D{tool_drives} H{heaters} S\"mnslice {n}-nozzle\" ; one tool drives all nozzles",
        f"M567 P0 E{ones}                       ; each drive takes its own colon-separated E value",
        "G10 P0 X0 Y0 Z0                      ; nozzle 1 is the reference point",
        "; nozzle offsets from nozzle 1 (machine frame, mm): "
        + " ".join(f"{x:g},{y:g}" for x, y in offs),
    ]
