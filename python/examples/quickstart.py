import numpy as np
import servo_client

client = servo_client.Client.http("http://127.0.0.1:8700")
client.configure("cam1", {"camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 4,
                          "setpoint": [[300, 200], [340, 200], [340, 280], [300, 280]]})
seen = np.array([[290.0, 190.0], [335.0, 195.0], [345.0, 285.0], [295.0, 290.0]])
result = client.step("cam1", seen)
print(result.status, "move the camera with", result.twist)  # vx vy vz (m/s), wx wy wz (rad/s)
