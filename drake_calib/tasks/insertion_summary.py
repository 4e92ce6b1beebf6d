"""Loading an insertion scenario and printing its result (shared by the CLI and sims/)."""
from drake_calib.tasks.insertion import Scenario


def load_scenario(path: str, child_name=None) -> Scenario:
    """A :class:`Scenario` from YAML (fields merged into the defaults)."""
    from pydrake.common.yaml import yaml_load_typed

    from drake_calib.errors import InputError
    try:
        return yaml_load_typed(schema=Scenario, filename=path, child_name=child_name,
                               defaults=Scenario())
    except (RuntimeError, ValueError, TypeError) as e:
        raise InputError(f"{path}: {e}") from None


def format_summary(result: dict) -> str:
    """One line per hole (misalignment, tilt, inserted, peak force) and the totals."""
    lines = ["hole | nominal: |δ| mm  tilt°  in  peak N | calibrated: |δ| mm  tilt°  in  peak N"]
    for e in result["holes"]:
        cells = []
        for k in ("nominal", "calibrated"):
            r, f = e[k], e[k]["peak_force_N"]
            cells.append(f"{r['misalignment_mm']:8.3f} {r['tilt_deg']:6.3f} "
                         f"{'yes' if r['inserted'] else 'NO ':>3} {'-' if f is None else f'{f:7.1f}':>7}")
        lines.append(f"{e['hole']:>4} | {cells[0]}          | {cells[1]}")
    lines.append(f"failed, nominal: {', '.join(result['failed_nominal']) or 'none'}")
    lines.append(f"failed, calibrated: {', '.join(result['failed_calibrated']) or 'none'}")
    if result["real_time_factor"] is not None:
        lines.append(f"contact: {result['contact_sim_time_s']:.1f} s simulated in "
                     f"{result['contact_wall_time_s']:.1f} s (real-time factor "
                     f"{result['real_time_factor']:.2f}; build {result['contact_build_time_s']:.1f} s)")
    lines.append(f"wall time {result['wall_time_s']:.1f} s")
    return "\n".join(lines)
