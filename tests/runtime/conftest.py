def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers", "mavlink: talks MAVLink over UDP on 127.0.0.1 (real MAVSDK / sitl-lite)"
    )
