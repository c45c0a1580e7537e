# b3d-wgpu in a container, for cohort runs on Kubernetes, Slurm (through Apptainer) or one
# machine (docs/cohorts.md#deployment).
#
#   docker build -t b3d-wgpu .
#   docker run --rm b3d-wgpu info --all                    # lavapipe only: no GPU passed in
#   docker run --rm --gpus all b3d-wgpu info --all         # NVIDIA: see the notes below
#   docker run --rm -v "$PWD/out:/out" b3d-wgpu \
#       fit --manifest /usr/local/share/b3d-wgpu/examples/cohort/manifest-fit.csv --out /out
#
# NVIDIA: wgpu reaches the GPU through Vulkan, not CUDA. The NVIDIA container toolkit mounts the
# driver's Vulkan ICD (nvidia_icd.json and the libraries it names) into the container only when
# the driver capabilities include `graphics`; `compute,utility` alone (the default of many setups)
# leaves the container with lavapipe, the software Vulkan driver that mesa-vulkan-drivers ships,
# and every kernel runs on the CPU. Hence NVIDIA_DRIVER_CAPABILITIES below. `b3d-wgpu info --all`
# names the adapters the container sees: an NVIDIA name means the ICD is in place.
# AMD and Intel GPUs: mesa-vulkan-drivers has RADV and ANV; pass /dev/dri into the container.

# --- build ------------------------------------------------------------------------------------
FROM rust:1-bookworm AS builder
WORKDIR /src
# The whole workspace: cargo reads every member's manifest (web/ too) even for `-p b3d-wgpu`;
# .dockerignore keeps target/, the fuzz corpus and the Python venv out of the context.
COPY . .
# --locked: the image gets exactly the dependency versions the project tests with (Cargo.lock).
# The cache mounts keep the registry and the build folder between builds (BuildKit); the binary
# is copied out because a cache mount is not part of the image.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p b3d-wgpu \
    && install -D -m 0755 target/release/b3d-wgpu /out/b3d-wgpu

# --- run --------------------------------------------------------------------------------------
FROM debian:bookworm-slim
# libvulkan1: the Vulkan loader wgpu opens; mesa-vulkan-drivers: lavapipe (CPU) and the mesa GPU
# drivers; ca-certificates for anything fetched over TLS by wrappers around the binary. libxext6
# and libx11-6: the NVIDIA Vulkan driver the toolkit mounts (libGLX_nvidia.so.0) links them even
# headless, and the loader skips the ICD without them (mesa's drivers pull libx11 but not libxext).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libvulkan1 mesa-vulkan-drivers ca-certificates \
        libxext6 libx11-6 \
    && rm -rf /var/lib/apt/lists/*
ENV NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics
COPY --from=builder /out/b3d-wgpu /usr/local/bin/b3d-wgpu
# The shipped example and the cohort examples, so that the image can check itself: the example
# manifest names ../../data/walk.trc, relative to its own folder.
COPY data/walk.trc /usr/local/share/b3d-wgpu/data/walk.trc
COPY examples/cohort /usr/local/share/b3d-wgpu/examples/cohort
WORKDIR /work
ENTRYPOINT ["b3d-wgpu"]
CMD ["--help"]
