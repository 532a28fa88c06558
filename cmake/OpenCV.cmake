# Debian ships OpenCVConfig.cmake only in the libopencv-dev meta package, which pulls in every
# module (contrib, dnn, viz...). We install just the four modules we use and find them here.
find_path(GDLAM_OPENCV_INCLUDE opencv2/core.hpp PATH_SUFFIXES opencv4 REQUIRED)
add_library(gdlam_opencv INTERFACE)
target_include_directories(gdlam_opencv SYSTEM INTERFACE ${GDLAM_OPENCV_INCLUDE})
foreach(module core imgproc imgcodecs videoio)
  find_library(GDLAM_OPENCV_${module} opencv_${module} REQUIRED)
  target_link_libraries(gdlam_opencv INTERFACE ${GDLAM_OPENCV_${module}})
endforeach()
