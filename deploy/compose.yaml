# Config used inside docker-compose: every service connects to the "router" container.
site: demo
zenoh:
  mode: client
  connect: [tcp/router:7447]
router:
  listen: [tcp/0.0.0.0:7447]
gateway:
  host: 0.0.0.0
  port: 8000
  db: /var/lib/forksight/forksight.db
sim:
  gateway_url: http://gateway:8000
  laser_hz: 2.0
