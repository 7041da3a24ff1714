# A C++ host project that finds an installed shapemend with CMake only:
#   cmake -S examples-c/cmake -B build -DCMAKE_PREFIX_PATH=<prefix> && cmake --build build
cmake_minimum_required(VERSION 3.16)
project(shapemend_cmake_example C CXX)

find_package(shapemend 0.1 REQUIRED)
message(STATUS "shapemend ${shapemend_VERSION}")

set(CMAKE_C_STANDARD 11)
set(CMAKE_CXX_STANDARD 17)
find_package(Threads REQUIRED)

add_executable(host ../host.cpp)
target_link_libraries(host PRIVATE shapemend::shapemend Threads::Threads)

add_executable(mesh_tool ../mesh_tool.c)
target_link_libraries(mesh_tool PRIVATE shapemend::shapemend m)

add_executable(mesh_tool_static ../mesh_tool.c)
target_link_libraries(mesh_tool_static PRIVATE shapemend::shapemend_static)
