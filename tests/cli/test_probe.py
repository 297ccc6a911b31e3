"""``cosim probe FILE.fmu [--identify]`` (cosim.cli.probe; registered into the CLI by ``register``)."""

import argparse


from cosim.plant.build import SATURATED_PLANT_DIR, build_fmu, build_plant_fmu
from cosim.cli.probe import register


def probe(argv):
    parser = argparse.ArgumentParser(prog="cosim")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["probe", *argv])
    return args.func(args)


SMALL = ["basis.harmonics=3", "control.samples=5", "sim.steps_per_period=28",
         "reference.sin=[[1.0,2.0]]", "reference.cos=[]"]


def test_probe_prints_interface(tmp_path, capsys):
    path = build_plant_fmu("3.0", 2, tmp_path)
    assert probe([str(path)]) == 0
    out = capsys.readouterr().out
    assert "FMI 3.0" in out and "interfaces   cs, me" in out
    assert "inputs       u (Float64)" in out and "states       x[1], x[2]" in out
    assert "getSetState=True" in out and "inputDerivatives=False" in out


def test_probe_identify_builtin(tmp_path, capsys):
    path = build_plant_fmu("2.0", 2, tmp_path)
    assert probe([str(path), "--identify", "--set", *SMALL]) == 0
    out = capsys.readouterr().out
    assert "superposition residual" in out and "NONLINEAR" not in out and "A_T =" in out


def test_probe_identify_reports_nonlinearity(capsys):
    path = build_fmu(SATURATED_PLANT_DIR)
    assert probe([str(path), "--identify", "--set", *SMALL, "plant.parameters.umax=0.5"]) == 0
    out = capsys.readouterr().out
    assert "NONLINEAR" in out and "warning: plant FMU 'SaturatedPlant' is not linear" in out


def test_probe_missing_output(tmp_path, capsys):
    path = build_plant_fmu("2.0", 2, tmp_path)
    assert probe([str(path), "--identify", "--set", *SMALL, "plant.output=yy"]) == 2
    assert "closest matches: y" in capsys.readouterr().err
