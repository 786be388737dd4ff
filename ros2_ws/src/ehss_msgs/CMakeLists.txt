cmake_minimum_required(VERSION 3.16)
project(ehss_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(action_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Result.msg"
  "msg/ValveCommand.msg"
  "msg/PlantState.msg"
  "msg/Reference.msg"
  "msg/ControllerState.msg"
  "msg/FmuOutputs.msg"
  "srv/ResetPlant.srv"
  "srv/StepPlant.srv"
  "srv/SetPlantState.srv"
  "srv/GetPlantState.srv"
  "srv/RunEpisode.srv"
  "action/Tune.action"
  DEPENDENCIES std_msgs action_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
