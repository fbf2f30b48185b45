#!/usr/bin/env bash
# Build OpenCV 3.4's opencv_traincascade and opencv_createsamples from source.
#
# These apps were dropped from OpenCV 4/5 (and are absent from every pip wheel),
# so we build them from the OpenCV 3.4 sources shipped inside PyPI's
# opencv-python==3.4.18.65 source package (sdist). Only package registries are
# needed (PyPI for the sdist and scikit-build; optional apt/pip for cmake/g++).
#
# Result: <repo>/.tools/opencv34/bin/opencv_{traincascade,createsamples}
# OpenCV itself is linked statically (BUILD_SHARED_LIBS=OFF), so the binaries
# need no LD_LIBRARY_PATH / RPATH; they depend only on libc/libstdc++/libm.
#
# Idempotent: does nothing if both binaries already exist and run.
# Environment knobs:
#   OPENCV34_WORK  work dir for download/sources/build (default: <repo>/../build/opencv34)
#   OPENCV34_PREFIX install prefix (default: <repo>/.tools/opencv34)
#   JOBS           parallel make jobs (default: 2)
#   FORCE=1        rebuild even if the binaries exist
set -euo pipefail

SCRIPT_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_ROOT="$(cd "${SCRIPT_DIR}/../../.." && pwd)"
WORK="${OPENCV34_WORK:-$(cd "${REPO_ROOT}/.." && pwd)/build/opencv34}"
PREFIX="${OPENCV34_PREFIX:-${REPO_ROOT}/.tools/opencv34}"
JOBS="${JOBS:-2}"
PYTHON="${PYTHON:-python3}"

OCV_PY_VERSION="3.4.18.65"
SDIST="opencv-python-${OCV_PY_VERSION}.tar.gz"
SDIST_SHA256="0c2d5ebd08420079d6ebdec7a247f0284d403edd87647e9fbcc474c5adcb310b"
SRC_DIR="${WORK}/opencv-python-${OCV_PY_VERSION}/opencv"
BUILD_DIR="${WORK}/build"
NICE=(nice -n 10)

log() { echo "[build_trainer] $*" >&2; }

binaries_ok() {
  local b
  for b in opencv_traincascade opencv_createsamples; do
    [[ -x "${PREFIX}/bin/${b}" ]] || return 1
    # Both print "Usage: ..." when run without arguments.
    local out
    out="$("${PREFIX}/bin/${b}" 2>&1 </dev/null || true)"
    [[ "${out}" == *Usage* ]] || return 1
  done
}

if [[ "${FORCE:-0}" != 1 ]] && binaries_ok; then
  log "already built: ${PREFIX}/bin/opencv_traincascade (FORCE=1 to rebuild)"
  exit 0
fi

# --- toolchain -------------------------------------------------------------
command -v c++ >/dev/null && command -v make >/dev/null || {
  log "C++ compiler / make missing; install with: sudo apt-get install -y build-essential"
  exit 1
}
mkdir -p "${WORK}/dl"
VENV="${WORK}/venv"
if [[ ! -x "${VENV}/bin/pip" ]]; then
  log "creating helper venv ${VENV}"
  "${PYTHON}" -m venv "${VENV}"
fi
# scikit-build is required so that `pip download` of the sdist can prepare
# metadata with --no-build-isolation.
# scikit-build 1.0 is a shim without skbuild.cmaker.CMaker, which the sdist's setup.py needs.
"${VENV}/bin/pip" install -q "scikit-build>=0.17,<1" "setuptools" "wheel"
if command -v cmake >/dev/null; then
  CMAKE="$(command -v cmake)"
else
  # OpenCV 3.4 declares cmake_minimum_required(3.x<3.5): CMake 4 rejects it.
  "${VENV}/bin/pip" install -q "cmake>=3.16,<4"
  CMAKE="${VENV}/bin/cmake"
fi
log "cmake: ${CMAKE} ($("${CMAKE}" --version | head -1))"

# --- sources ---------------------------------------------------------------
if [[ ! -f "${WORK}/dl/${SDIST}" ]]; then
  log "downloading ${SDIST} from PyPI"
  "${VENV}/bin/pip" download --no-deps --no-binary :all: --no-build-isolation \
    "opencv-python==${OCV_PY_VERSION}" -d "${WORK}/dl"
fi
echo "${SDIST_SHA256}  ${WORK}/dl/${SDIST}" | sha256sum -c -
if [[ ! -f "${SRC_DIR}/CMakeLists.txt" ]]; then
  log "extracting sources into ${WORK}"
  tar -xzf "${WORK}/dl/${SDIST}" -C "${WORK}"
fi

# --- configure (minimal, static, no GUI/video/IPP/OpenCL/CUDA/TBB) ----------
mkdir -p "${BUILD_DIR}"
log "configuring in ${BUILD_DIR}"
"${NICE[@]}" "${CMAKE}" -S "${SRC_DIR}" -B "${BUILD_DIR}" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_INSTALL_PREFIX="${PREFIX}" \
  -DBUILD_SHARED_LIBS=OFF \
  -DBUILD_LIST="core,imgproc,imgcodecs,videoio,highgui,flann,features2d,calib3d,objdetect" \
  -DBUILD_opencv_apps=ON \
  -DBUILD_APPS_LIST="traincascade;createsamples" \
  -DBUILD_TESTS=OFF -DBUILD_PERF_TESTS=OFF -DBUILD_EXAMPLES=OFF -DBUILD_DOCS=OFF \
  -DBUILD_JAVA=OFF -DBUILD_opencv_python2=OFF -DBUILD_opencv_python3=OFF \
  -DBUILD_opencv_python_bindings_generator=OFF -DBUILD_opencv_java_bindings_generator=OFF \
  -DBUILD_PACKAGE=OFF -DINSTALL_C_EXAMPLES=OFF -DINSTALL_PYTHON_EXAMPLES=OFF \
  -DENABLE_PRECOMPILED_HEADERS=OFF -DENABLE_CCACHE=OFF \
  -DBUILD_ZLIB=ON -DBUILD_PNG=ON -DBUILD_JPEG=ON -DWITH_PNG=ON -DWITH_JPEG=ON \
  -DWITH_TIFF=OFF -DWITH_WEBP=OFF -DWITH_OPENEXR=OFF -DWITH_JASPER=OFF \
  -DWITH_GTK=OFF -DWITH_QT=OFF -DWITH_OPENGL=OFF -DWITH_VTK=OFF \
  -DWITH_FFMPEG=OFF -DWITH_GSTREAMER=OFF -DWITH_V4L=OFF -DWITH_LIBV4L=OFF \
  -DWITH_1394=OFF -DWITH_GPHOTO2=OFF -DWITH_OPENNI=OFF -DWITH_OPENNI2=OFF \
  -DWITH_IPP=OFF -DWITH_OPENCL=OFF -DWITH_CUDA=OFF -DWITH_TBB=OFF -DWITH_OPENMP=OFF \
  -DWITH_EIGEN=OFF -DWITH_LAPACK=OFF -DWITH_PROTOBUF=OFF -DWITH_ITT=OFF \
  -DWITH_GDAL=OFF -DWITH_GDCM=OFF -DWITH_VA=OFF -DWITH_VA_INTEL=OFF \
  -DWITH_QUIRC=OFF -DWITH_TENGINE=OFF -DWITH_OPENVX=OFF -DWITH_HALIDE=OFF

# --- build + install --------------------------------------------------------
log "building with -j${JOBS}"
start=$(date +%s)
"${NICE[@]}" make -C "${BUILD_DIR}" -j"${JOBS}" opencv_traincascade opencv_createsamples
"${NICE[@]}" make -C "${BUILD_DIR}" install
log "build+install took $(( $(date +%s) - start )) s"

binaries_ok || { log "binaries missing or not runnable in ${PREFIX}/bin"; exit 1; }
log "OK: ${PREFIX}/bin/opencv_traincascade, ${PREFIX}/bin/opencv_createsamples"
