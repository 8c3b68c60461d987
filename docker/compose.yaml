# docker compose -f docker/compose.yaml up --build
# Set PIEZO_LAB_TOKEN (e.g. in .env) and open http://localhost:8080/?token=$PIEZO_LAB_TOKEN
services:
  piezo-lab:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    environment:
      PIEZO_LAB_TOKEN: ${PIEZO_LAB_TOKEN:?set PIEZO_LAB_TOKEN (8+ letters or digits)}
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - piezo-lab-data:/data
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/api/health"]
      interval: 10s
      timeout: 3s
      retries: 3
    restart: unless-stopped
volumes:
  piezo-lab-data:
