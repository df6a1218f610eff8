-- Both FMUs loaded and connected by hand in OMSimulator (no SSP), run to an exact stop time.
-- Run in the folder that holds RotaryPendulum.fmu and the controller FMU (cosim build's build/):
--   OMSimulator omsimulator_fmus.lua                  (native controller, 45 s)
--   CONTROLLER=IHMPCControllerPy.fmu STOP=10 OMSimulator omsimulator_fmus.lua
-- The plant starts hanging (alpha0 = pi), the controller swings it up, catches and balances;
-- OMSimulator steps in parallel (Jacobi), so the controller's io_delay should be 1 (a variant:
-- cosim build --set controller.io_delay=1); the result file holds every variable.
local controller = os.getenv("CONTROLLER") or "IHMPCController.fmu"
local stop = tonumber(os.getenv("STOP") or "45")
local result = os.getenv("RESULT") or "omsimulator_fmus.csv"

oms_setTempDirectory("./oms-temp/")
oms_newModel("pend")
oms_addSystem("pend.root", oms_system_wc)
oms_addSubModel("pend.root.plant", "RotaryPendulum.fmu")
oms_addSubModel("pend.root.controller", controller)
oms_addConnection("pend.root.controller.Vm", "pend.root.plant.Vm")
oms_addConnection("pend.root.plant.theta", "pend.root.controller.theta")
oms_addConnection("pend.root.plant.alpha", "pend.root.controller.alpha")
oms_setResultFile("pend", result)
oms_setStopTime("pend", stop)
oms_setFixedStepSize("pend.root", 0.002)
oms_instantiate("pend")
oms_initialize("pend")
oms_simulate("pend")
oms_terminate("pend")
oms_delete("pend")
