# A C program that finds an installed mvrefine (tools/install --prefix P; then
# cmake -DCMAKE_PREFIX_PATH=P) and links it: examples/c/correct_views.c.
cmake_minimum_required(VERSION 3.13)
project(mvrefine_example C)
find_package(mvrefine 0.1 REQUIRED)
add_executable(correct_views ../c/correct_views.c)
set_property(TARGET correct_views PROPERTY C_STANDARD 99)
target_link_libraries(correct_views PRIVATE mvrefine::mvrefine m)
