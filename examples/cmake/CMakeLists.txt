# C programs that find an installed mvrefine (tools/install --prefix P; then
# cmake -DCMAKE_PREFIX_PATH=P) and link it: examples/c/correct_views.c against the
# shared library and against the static one, and examples/c/online_map.c (the online
# mapping loop) against the shared one.
cmake_minimum_required(VERSION 3.13)
project(mvrefine_example C)
find_package(mvrefine 0.1 REQUIRED)
foreach(variant IN ITEMS shared static)
  add_executable(correct_views_${variant} ../c/correct_views.c)
  set_property(TARGET correct_views_${variant} PROPERTY C_STANDARD 99)
endforeach()
target_link_libraries(correct_views_shared PRIVATE mvrefine::mvrefine m)
target_link_libraries(correct_views_static PRIVATE mvrefine::mvrefine_static m)
add_executable(online_map ../c/online_map.c)
set_property(TARGET online_map PROPERTY C_STANDARD 99)
target_link_libraries(online_map PRIVATE mvrefine::mvrefine)
