# Included into the interface build by scripts/build_interfaces.py (CMAKE_PROJECT_INCLUDE).
#
# The ROS 2 wheels' exported CMake targets (<pkg>::<pkg>__rosidl_generator_py) carry the
# include directories of the machine the wheels were built on: that Python's headers and its
# numpy's (/opt/python/cp311-cp311/...). CMake refuses to generate a build that uses a target
# naming a missing directory. At the end of the configure step, before generation, every
# imported target's missing Python / numpy include directory is replaced by this
# interpreter's (ORTHOCAL_PYTHON_INCLUDE_DIR, ORTHOCAL_NUMPY_INCLUDE_DIR); any other missing
# directory stops the build with its name. The installed files are not changed.
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _orthocal_fix_wheel_targets)

function(_orthocal_fix_wheel_targets)
  foreach(_var ORTHOCAL_PYTHON_INCLUDE_DIR ORTHOCAL_NUMPY_INCLUDE_DIR)
    if(NOT IS_DIRECTORY "${${_var}}")
      message(FATAL_ERROR "${_var} is not a directory: '${${_var}}'")
    endif()
  endforeach()
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_target ${_targets})
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_fixed)
    set(_changed FALSE)
    foreach(_dir ${_dirs})
      if(NOT _dir MATCHES "^\\$<" AND NOT EXISTS "${_dir}")
        if(_dir MATCHES "/include/python3\\.[0-9]+$")
          set(_dir "${ORTHOCAL_PYTHON_INCLUDE_DIR}")
        elseif(_dir MATCHES "/numpy/(_core|core)/include$")
          set(_dir "${ORTHOCAL_NUMPY_INCLUDE_DIR}")
        else()
          message(FATAL_ERROR
            "imported target ${_target} names a missing include directory: ${_dir}")
        endif()
        set(_changed TRUE)
      endif()
      list(APPEND _fixed "${_dir}")
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _fixed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
      message(STATUS "${_target}: Python and numpy include directories set to this interpreter's")
    endif()
  endforeach()
endfunction()
