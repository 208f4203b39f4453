"""Simulator clients: standalone scripts run by file path in the simulators' own venvs (`eval/remote.py`:
`run_client(env_python(name), CLIENTS / "<name>_client.py", ...)`); they import only the standard library,
numpy, openpi_client and their simulator, so nothing here is imported by the package."""
