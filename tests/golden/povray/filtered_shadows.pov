// raycheck export for POV-Ray 3.7 (generated: numbers and keywords only)
// render with +W40 +H30 -A (1 x 1 samples per pixel of 40 x 30)
#version 3.7;
global_settings { assumed_gamma 1.0 max_trace_level 7 adc_bailout 0.0039215686274509803 ambient_light rgb <1,0.90000000000000002,0.80000000000000004> }
background { rgb <0.050000000000000003,0.10000000000000001,0.20000000000000001> }
camera { perspective
  location <1.5,2,6>
  direction <-0.35005942871298629,-0.40840266683181736,-1.4002377148519451>
  right <1.5549617495197303,-0.15549617495197302,-0.34338738635227378>
  up <0.03874564217014638,1.1487610395617058,-0.3447417137480342>
}
// light 0
light_source { <5,8,6> color rgb <0.69999999999999996,0.69999999999999996,0.69999999999999996> }
// light 1
light_source { <-6,5,3> color rgb <0.29999999999999999,0.29999999999999999,0.34999999999999998> }
#declare RC_T0 = texture { pigment { rgbt <1,1,1,0.90000000000000002> } finish { ambient 0 diffuse 0.10000000000000001 brilliance 1 phong 0.80000000000000004 phong_size 200 specular 0 reflection 0 } }
#declare RC_T1 = texture { pigment { rgbt <0.90000000000000002,0.20000000000000001,0.10000000000000001,0> } finish { ambient 0.10000000000000001 diffuse 0.69999999999999996 brilliance 1 phong 0.40000000000000002 phong_size 30 specular 0 reflection 0 } }
// object 0
#declare RC_O0 = sphere { <0,0,0>, 1
  texture { RC_T0 }
  interior { ior 1.5 }
};
// object 1
#declare RC_O1 = plane { <0,1,0>, 0
  texture { RC_T1 }
  matrix <1,0,0,0,1,0,0,0,1,0,-1,0>
};
object { RC_O0 }  // object 0
object { RC_O1 }  // object 1
