"""`rdv plant` argument handling: bad configuration is reported with its field, exit code 2."""

from sim_plant.main import main


def test_bad_inertia_named_and_exit_code(capsys):
    rc = main(["--standalone", "--set", "plant.target.inertia_T_kgm2=[[1,0,0],[0,-1,0],[0,0,1]]"])
    assert rc == 2
    assert "plant.target.inertia_T_kgm2" in capsys.readouterr().err


def test_unknown_plant_key_named(capsys):
    assert main(["--standalone", "--set", "plant.imu.gyro_noize=1"]) == 2
    assert "plant.imu.gyro_noize" in capsys.readouterr().err
