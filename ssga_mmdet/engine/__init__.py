from .dynamic_stop_hook import DynamicStopHook

__all__ = ['DynamicStopHook']
