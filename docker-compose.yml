# forksight fleet: Zenoh router, gateway (SQLite on a volume) and simulated AGVs.
# Every AGV is the same five services; add an AGV by copying one x-agv block with a new id
# (each command here is started as a process by tests/system/test_system_integration.py).
x-service: &service
  image: forksight:latest
  build: .
  restart: unless-stopped
  depends_on: [router]
  environment:
    FORKSIGHT_SITE: demo

services:
  router:
    <<: *service
    depends_on: []
    command: ["serve", "router", "--config", "deploy/compose.yaml"]
    ports: ["7447:7447"]

  gateway:
    <<: *service
    command: ["serve", "gateway", "--config", "deploy/compose.yaml"]
    ports: ["8000:8000"]
    volumes: ["gateway-db:/var/lib/forksight"]

  agv1-sim:
    <<: *service
    command: ["serve", "sim-agv", "--agv", "agv1", "--config", "deploy/compose.yaml"]
  agv1-laser:
    <<: *service
    command: ["serve", "laser", "--agv", "agv1", "--config", "deploy/compose.yaml"]
  agv1-camera:
    <<: *service
    command: ["serve", "camera", "--agv", "agv1", "--config", "deploy/compose.yaml"]
  agv1-fusion:
    <<: *service
    command: ["serve", "fusion", "--agv", "agv1", "--config", "deploy/compose.yaml"]
  agv1-safety:
    <<: *service
    command: ["serve", "safety", "--agv", "agv1", "--config", "deploy/compose.yaml"]

  agv2-sim:
    <<: *service
    command: ["serve", "sim-agv", "--agv", "agv2", "--config", "deploy/compose.yaml"]
  agv2-laser:
    <<: *service
    command: ["serve", "laser", "--agv", "agv2", "--config", "deploy/compose.yaml"]
  agv2-camera:
    <<: *service
    command: ["serve", "camera", "--agv", "agv2", "--config", "deploy/compose.yaml"]
  agv2-fusion:
    <<: *service
    command: ["serve", "fusion", "--agv", "agv2", "--config", "deploy/compose.yaml"]
  agv2-safety:
    <<: *service
    command: ["serve", "safety", "--agv", "agv2", "--config", "deploy/compose.yaml"]

volumes:
  gateway-db: {}
