# One job after another in this process (Hydra's default).
_target_: hydra._internal.core_plugins.basic_launcher.BasicLauncher
