//! Data set CSV files (`run,t,x,y,yaw,v,delta`): reading and writing (being built).
